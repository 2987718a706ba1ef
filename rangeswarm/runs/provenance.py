"""Provenance of a result file, and the one JSON writer of summary.json and stress.json.

``provenance(engine, clock, started)`` says what produced a result: the rangeswarm
version, the git commit when the package runs from a checkout (read from the .git files,
no subprocess; None elsewhere), the command line, the versions of Python, numpy, zenoh and
rerun (from the installed distributions' metadata: nothing is imported), the engine, the
clock and the start time (UTC, ISO 8601). ``write_json`` writes strict JSON: a non-finite
float (NaN, inf) becomes null, never an ``Infinity`` or ``NaN`` token.
"""

from __future__ import annotations

import json
import math
import platform
import shlex
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from rangeswarm.runs.atomic import write_text

DISTRIBUTIONS = {"numpy": "numpy", "zenoh": "eclipse-zenoh", "rerun": "rerun-sdk"}
CHECKOUT = Path(__file__).resolve().parents[2]  # the checkout, if installed from one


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
        "commit": git_commit(),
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
