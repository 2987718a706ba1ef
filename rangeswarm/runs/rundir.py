"""Run directories: one per run, created exclusively, never mixed with an older run's files,
and private to the user who runs it (docs/runs.md).

A run directory holds what the run's children read (scenario.toml) and what review and
figures trust (steps.bin, trace.npz, summary.json): it is made with mode 0700, and an
existing one (``--out``, the default root ``runs/``) is refused unless this user owns it
and no one else may write to it or move it away (its parent: owned by this user or root,
and writable by no one else unless sticky, as /tmp is). Group write counts as no one
else's only for the user's private group (umask 002)."""

from __future__ import annotations

import argparse
import grp
import os
import pwd
import re
import shutil
import stat
import time
from pathlib import Path

from rangeswarm.runs.trace import RunDirError

RUN_FILES = ("scenario.toml", "summary.json", "steps.bin", "trace.npz", "stress.json")


def safe_name(name: str) -> str:
    """A scenario name usable as one path component: letters, digits, '_', '.', '-' (others
    become '_'), no leading or trailing dots or dashes, at most 64 characters."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip("._-")[:64].strip("._-")
    return cleaned or "scenario"


PRIVATE = 0o700  # the mode of the directories a run makes


def _private_group(gid: int) -> bool:
    """Whether ``gid`` is this user's private group (named after the user, the user's
    primary group, no other member): then group write (umask 002) lets in no one else."""
    try:
        me, group = pwd.getpwuid(os.geteuid()), grp.getgrgid(gid)
    except KeyError:
        return False
    return gid == me.pw_gid and group.gr_name == me.pw_name and \
        set(group.gr_mem) <= {me.pw_name}


def _others_may_write(st: os.stat_result) -> bool:
    return bool(st.st_mode & stat.S_IWOTH) or (
        bool(st.st_mode & stat.S_IWGRP) and not _private_group(st.st_gid))


def check_private(path: Path, what: str) -> None:
    """RunDirError unless the directory ``path`` is this user's, writable by no one else,
    in a parent that no one else may rename it in."""
    me = os.geteuid()
    st = path.stat()
    if st.st_uid != me:
        raise RunDirError(f"{what}: owned by another user (uid {st.st_uid}), who could replace "
                          "the files a run's processes read: refused")
    if _others_may_write(st):
        raise RunDirError(f"{what}: writable by other users (mode "
                          f"{stat.S_IMODE(st.st_mode):04o}): refused (chmod go-w it)")
    parent = path.absolute().parent.stat()
    if parent.st_uid not in (me, 0) or (
            _others_may_write(parent) and not parent.st_mode & stat.S_ISVTX):
        raise RunDirError(f"{what}: its parent directory lets another user move it away or "
                          "replace it (owned by another user, or writable by others and not "
                          "sticky): refused")


def private_dir(path: Path, what: str) -> Path:
    """``path``, made (mode 0700, parents as needed) if missing, else checked by
    ``check_private``."""
    try:
        path.mkdir(parents=True, mode=PRIVATE)
    except FileExistsError:
        pass
    except OSError as exc:
        raise RunDirError(f"{what}: cannot create it: {exc.strerror}") from None
    if not path.is_dir():
        raise RunDirError(f"{what}: exists and is not a directory")
    check_private(path, what)
    return path


def default_run_dir(name: str, kind: str) -> Path:
    """A new, empty runs/<name>-<kind>-<UTC timestamp>[-2, -3, ...], created exclusively:
    two runs started in the same second never share one."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = Path("runs") / f"{safe_name(name)}-{kind}-{stamp}"
    private_dir(base.parent, f"the run root {base.parent}")
    for attempt in range(1, 10_000):
        path = base if attempt == 1 else base.with_name(f"{base.name}-{attempt}")
        try:
            path.mkdir(mode=PRIVATE)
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
    if out.is_dir():
        check_private(out, f"--out {out}")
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
    return private_dir(out, f"--out {out}")


def discard_if_empty(args: argparse.Namespace) -> None:
    """After a failed command: remove the run directory it created if it is still empty."""
    made = getattr(args, "run_dir_made", None)
    if isinstance(made, Path) and made.is_dir() and not any(made.iterdir()):
        made.rmdir()
