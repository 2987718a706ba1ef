"""Files written whole or not at all (docs/runs.md, "A full disk").

Every derived file (trace.npz, summary.json, stress.json and its CSV files, scenario files,
figures) is written under a temporary name in its own directory and renamed over its final
name (``os.replace``) only once it is complete and closed: a full disk, a quota or a kill
leaves the previous file, or none, never a partial one. A write that fails raises
WriteFailed, which names the file; the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


class WriteFailed(OSError):
    """A file that could not be written (a full disk, a quota, a read-only place); nothing
    partial was left under its name. ``kept`` may say what the caller kept instead."""

    def __init__(self, path: Path, cause: OSError, kept: str = "") -> None:
        super().__init__(cause.errno, cause.strerror or str(cause))
        self.path = path
        self.kept = kept

    def __str__(self) -> str:
        text = f"cannot write {self.path}: {self.strerror}"
        return text + (f"; kept: {self.kept}" if self.kept else "")


@contextlib.contextmanager
def replacing(path: Path, mode: int = 0o666) -> Iterator[BinaryIO]:
    """A new binary file that becomes ``path`` when the block ends without an error; on any
    error it is removed and ``path`` is left as it was. ``mode`` as for ``os.open`` (the
    umask applies). The file's ``name`` is ``path`` (what it becomes). OSError from the
    block or the file system is raised as WriteFailed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, mode)
    except OSError as exc:
        raise WriteFailed(path, exc) from exc
    try:
        with os.fdopen(fd, "w+b") as f:
            f.raw.name = str(path)  # type: ignore[attr-defined]
            yield f
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, WriteFailed):
            raise WriteFailed(path, exc) from exc
        raise


def write_bytes(path: Path, data: bytes, mode: int = 0o666) -> None:
    """Write ``data`` to ``path`` whole or not at all (``replacing``)."""
    with replacing(path, mode) as f:
        f.write(data)


def write_text(path: Path, text: str, mode: int = 0o666) -> None:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (``replacing``)."""
    write_bytes(path, text.encode(), mode)
