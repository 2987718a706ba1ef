"""Provenance of a result file, and the one JSON writer of summary.json and stress.json.

``provenance(engine, clock, started)`` says what produced a result: the rangeswarm
version, the SHA-256 of the package's sources (``code``), the git commit when the package
runs from a checkout (read from the .git files; None elsewhere) with whether its working
tree differs from that commit (``dirty``, and ``diff``: a digest of the difference, from
``git``; both None outside a checkout or without git), the command line, the versions of
Python, numpy, zenoh and rerun (from the installed distributions' metadata: nothing is
imported), the engine, the clock and the start time (UTC, ISO 8601). ``write_json`` writes
strict JSON: a non-finite float (NaN, inf) becomes null, never an ``Infinity`` or ``NaN``
token.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from rangeswarm.runs.atomic import write_text

DISTRIBUTIONS = {"numpy": "numpy", "zenoh": "eclipse-zenoh", "rerun": "rerun-sdk"}
PACKAGE = Path(__file__).resolve().parents[1]  # the rangeswarm package's folder
CHECKOUT = PACKAGE.parent  # the checkout, if installed from one
GIT_TIMEOUT = 30  # seconds for one git command


def version() -> str:
    """The installed rangeswarm version ("unknown" when not installed)."""
    try:
        return metadata.version("rangeswarm")
    except metadata.PackageNotFoundError:
        return "unknown"


def _distribution(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def git_commit(root: Path = CHECKOUT) -> str | None:
    """The commit checked out at ``root`` (a repository or a worktree), or None."""
    dot = root / ".git"
    if dot.is_file():  # a worktree: "gitdir: <path>"
        text = _read(dot) or ""
        if not text.startswith("gitdir:"):
            return None
        git_dir = (root / text.removeprefix("gitdir:").strip()).resolve()
    elif dot.is_dir():
        git_dir = dot
    else:
        return None
    head = _read(git_dir / "HEAD")
    if head is None:
        return None
    if not head.startswith("ref:"):
        return head if _is_sha(head) else None
    ref = head.removeprefix("ref:").strip()
    common = _read(git_dir / "commondir")
    common_dir = (git_dir / common).resolve() if common else git_dir
    for base in (git_dir, common_dir):
        sha = _read(base / ref)
        if sha and _is_sha(sha):
            return sha
    packed = _read(common_dir / "packed-refs") or ""
    for line in packed.splitlines():
        sha, _, name = line.partition(" ")
        if name == ref and _is_sha(sha):
            return sha
    return None


def _is_sha(text: str) -> bool:
    return len(text) in (40, 64) and all(c in "0123456789abcdef" for c in text)


def code_digest(root: Path | None = None) -> str:
    """SHA-256 of the rangeswarm package's sources (names and bytes) under ``root`` (default:
    the package's folder): equal wherever the same code runs (a Dask worker, a resumed
    stress run), whether it runs from a checkout (whose process folders are linked into
    the package) or from a wheel (where they are copies)."""
    root = PACKAGE if root is None else root
    found: list[tuple[str, Path]] = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        rel = Path(folder).relative_to(root)
        found += [((rel / name).as_posix(), Path(folder, name)) for name in names
                  if name.endswith(".py")]
    h = hashlib.sha256()
    for name, path in sorted(found):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _git(root: Path, *args: str) -> bytes | None:
    """The output of one read-only git command in ``root`` (None if git fails). External
    diff drivers, text conversions and the fsmonitor hook are off: nothing but git runs."""
    cmd = ["git", "-C", str(root), "-c", "core.fsmonitor=false", "-c", "diff.external=",
           *args]
    env = os.environ | {"GIT_OPTIONAL_LOCKS": "0", "LC_ALL": "C"}  # never write the index
    try:
        done = subprocess.run(cmd, capture_output=True, timeout=GIT_TIMEOUT, env=env,
                              stdin=subprocess.DEVNULL, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def package_folders(root: Path, package: str) -> list[str]:
    """The folders of ``root`` that make up the package: ``package`` and the folders its
    links point to (``rangeswarm/channel -> ../channel``), relative to ``root``."""
    folders = [package]
    base = root.resolve()
    for link in sorted((root / package).iterdir()) if (root / package).is_dir() else []:
        target = link.resolve()
        if link.is_symlink() and target.is_dir() and target.is_relative_to(base):
            folders.append(target.relative_to(base).as_posix())
    return folders


def git_state(root: Path = CHECKOUT, package: str = PACKAGE.name) -> dict[str, Any]:
    """Whether the checkout at ``root`` differs from its commit: ``dirty``, and ``diff``,
    ``sha256:`` of ``git diff HEAD`` (binary, every tracked file) followed by the names and
    bytes of the untracked, not ignored files of the package (``package_folders``); None
    for both outside a checkout or when git cannot tell."""
    if git_commit(root) is None:
        return {"dirty": None, "diff": None}
    diff = _git(root, "diff", "HEAD", "--binary", "--no-ext-diff", "--no-textconv",
                "--no-color")
    others = _git(root, "ls-files", "--others", "--exclude-standard", "-z", "--",
                  *package_folders(root, package))
    if diff is None or others is None:
        return {"dirty": None, "diff": None}
    h = hashlib.sha256(diff)
    names = sorted(n for n in others.decode("utf-8", "surrogateescape").split("\0") if n)
    for name in names:
        path = root / name
        h.update(b"\0" + name.encode("utf-8", "surrogateescape") + b"\0")
        h.update(path.read_bytes() if path.is_file() and not path.is_symlink() else b"")
    dirty = bool(diff) or bool(names)
    return {"dirty": dirty, "diff": f"sha256:{h.hexdigest()}" if dirty else None}


def csv_comment(origin: dict[str, Any]) -> str:
    """The first line of trials.csv and summary.csv: what produced them, from the
    ``provenance`` member (no time: a resumed run writes the same line)."""
    dirty = {None: "unknown", False: "no", True: "yes"}[origin["dirty"]]
    return (f"# rangeswarm {origin['rangeswarm']}, code sha256:{origin['code']}, commit "
            f"{origin['commit'] or 'none'}, dirty {dirty}"
            + (f", diff {origin['diff']}" if origin["diff"] else ""))


def now(t: float | None = None) -> str:
    """A UTC time (default: now), ISO 8601 to the millisecond (a run's start time)."""
    t = time.time() if t is None else t
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"


def command_line(argv: list[str] | None = None) -> str:
    """The command that runs, as a shell would read it (``swarm`` for the entry point)."""
    args = list(sys.argv if argv is None else argv)
    if args and Path(args[0]).name == "swarm":
        args[0] = "swarm"
    return shlex.join(args)


def provenance(engine: str, clock: str, started: str | None = None) -> dict[str, Any]:
    """The ``provenance`` member of summary.json and stress.json."""
    return {
        "rangeswarm": version(),
        "code": code_digest(),
        "commit": git_commit(),
        **git_state(),
        "command": command_line(),
        "python": platform.python_version(),
        **{name: _distribution(dist) for name, dist in DISTRIBUTIONS.items()},
        "engine": engine,
        "clock": clock,
        "started": started or now(),
    }


def finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (recursively)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def dumps(doc: dict[str, Any]) -> str:
    """Strict JSON text of ``doc`` (non-finite floats as null), indented, one final newline."""
    return json.dumps(finite(doc), indent=2, allow_nan=False) + "\n"


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` to ``path`` as strict JSON (``dumps``), whole or not at all
    (rangeswarm.runs.atomic)."""
    write_text(path, dumps(doc))
