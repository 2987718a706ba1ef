"""Run directories: one per run, created exclusively, never mixed with an older run's files
(docs/runs.md)."""

from __future__ import annotations

import argparse
import re
import shutil
import time
from pathlib import Path

from rangeswarm.trace import RunDirError

RUN_FILES = ("scenario.toml", "summary.json", "steps.bin", "trace.npz", "stress.json",
             "journal.jsonl")


def safe_name(name: str) -> str:
    """A scenario name usable as one path component: letters, digits, '_', '.', '-' (others
    become '_'), no leading or trailing dots or dashes, at most 64 characters."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip("._-")[:64].strip("._-")
    return cleaned or "scenario"


def default_run_dir(name: str, kind: str) -> Path:
    """A new, empty runs/<name>-<kind>-<UTC timestamp>[-2, -3, ...], created exclusively:
    two runs started in the same second never share one."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = Path("runs") / f"{safe_name(name)}-{kind}-{stamp}"
    base.parent.mkdir(parents=True, exist_ok=True)
    for attempt in range(1, 10_000):
        path = base if attempt == 1 else base.with_name(f"{base.name}-{attempt}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RunDirError(f"{base}: no free run directory name")


def run_dir(args: argparse.Namespace, name: str, kind: str) -> Path:
    """The run directory of a command: ``--out`` (refused if it is a file, or a non-empty
    directory unless ``--force``, which replaces a previous run directory whole), else a
    new default one (docs/runs.md)."""
    if not args.out:
        args.run_dir_made = default_run_dir(name, kind)
        return Path(args.run_dir_made)
    out = Path(args.out)
    args.run_dir_made = None if out.exists() else out
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not getattr(args, "force", False):
            raise RunDirError(f"--out {out}: not empty (a previous run?); give --force to "
                              "replace it whole")
        resolved, cwd = out.resolve(), Path.cwd().resolve()
        if out.is_symlink() or resolved in (cwd, *cwd.parents) \
                or not any((out / f).exists() for f in RUN_FILES):
            raise RunDirError(f"--out {out}: --force replaces only a run directory (one "
                              f"with {' or '.join(RUN_FILES[:2])}), not this one")
        try:
            shutil.rmtree(out)
        except OSError as exc:
            raise RunDirError(f"--out {out}: cannot remove it: {exc}") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"--out {out}: cannot create it: {exc.strerror}") from None
    return out


def discard_if_empty(args: argparse.Namespace) -> None:
    """After a failed command: remove the run directory it created if it is still empty."""
    made = getattr(args, "run_dir_made", None)
    if isinstance(made, Path) and made.is_dir() and not any(made.iterdir()):
        made.rmdir()
