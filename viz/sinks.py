"""Where a recording goes: an .rrd file, a live viewer, a running viewer, or several at once.

Viewers are started as separate ``rerun`` processes bound to 127.0.0.1 (``rr.spawn`` and
``rr.serve_web_viewer`` listen on 0.0.0.0), in their own session so that they outlive the
recording process: the user closes them.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO
from urllib.parse import quote

import rerun as rr

APP_ID = "rangeswarm"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def proxy_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def web_url(web: int, port: int) -> str:
    """The address of a web viewer on port ``web`` showing the proxy on ``port``."""
    return f"http://127.0.0.1:{web}/?url={quote(proxy_url(port), safe='')}"


def rerun_executable() -> str:
    """The viewer binary itself (the ``rerun`` script on PATH would run it as a child, which
    terminating the script leaves running)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).parent / "rerun"
        if binary.is_file():
            return str(binary)
    return "rerun"


def start_viewer(*args: str, log: int | IO[bytes] = subprocess.DEVNULL) -> subprocess.Popen[bytes]:
    """A viewer process bound to 127.0.0.1 with ``args``, in its own session (it outlives
    ours), its output to ``log``."""
    env = os.environ | {"RERUN_APP_ONLY": "true"}
    return subprocess.Popen(
        [rerun_executable(), "--bind", "127.0.0.1", *args], env=env, start_new_session=True,
        stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
    )


def stop_viewer(viewer: subprocess.Popen[bytes]) -> None:
    """Terminate a viewer started here (its whole process group), kill it if it lingers."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, sig)
        try:
            viewer.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


@dataclass
class Sinks:
    """A RecordingStream with its sinks; use as a context manager (flushes on exit)."""

    stream: rr.RecordingStream
    path: Path | None = None
    urls: list[str] = field(default_factory=list)
    viewers: list[subprocess.Popen[bytes]] = field(default_factory=list)  # started here
    web: str | None = None  # the web viewer's address, if one was started

    def close(self) -> None:
        self.stream.flush(timeout_sec=10.0)
        self.stream.disconnect()

    def __enter__(self) -> Sinks:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@dataclass(frozen=True)
class LiveViewer:
    """A viewer started for ``--live``: its process, the proxy URL a recording streams to,
    and the web viewer's address (None: the native viewer, DISPLAY being set)."""

    process: subprocess.Popen[bytes]
    url: str
    web: str | None

    def notice(self) -> str:
        """What to tell the user: where it is and how to stop it."""
        where = f"web viewer at {self.web}" if self.web else f"native viewer on {self.url}"
        pid = self.process.pid
        return f"viz: {where} (rerun process {pid} goes on after the run: kill {pid} to stop it)"


def _port(port: int | None, flag: str) -> int:
    """``port`` if it is free on 127.0.0.1 (VizError naming ``flag`` if not), else a free
    one."""
    if port is None:
        return free_port()
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            from rangeswarm.viz.options import VizError

            raise VizError(f"{flag} {port}: cannot listen there on 127.0.0.1 ({exc.strerror})"
                           ) from None
    return port


LIVE: list[subprocess.Popen[bytes]] = []  # every viewer start_live started (they outlive us)


def start_live(port: int | None = None, web_port: int | None = None) -> LiveViewer:
    """A new viewer on 127.0.0.1: native if DISPLAY is set, else the web viewer (no GPU
    needed). Fixed ``port`` (its gRPC proxy) and ``web_port`` (the web viewer's page) let an
    SSH tunnel forward them; by default free ports. The process is kept in LIVE."""
    port = _port(port, "--viewer-port")
    if os.environ.get("DISPLAY"):
        live = LiveViewer(start_viewer("--port", str(port)), proxy_url(port), None)
    else:
        web = _port(web_port, "--web-port")
        live = LiveViewer(start_viewer("--serve-web", "--port", str(port), "--web-viewer-port",
                                       str(web)), proxy_url(port), web_url(web, port))
    LIVE.append(live.process)
    return live


def open_sinks(run: str, record: Path | None = None, live: bool = False,
               viewer: str | Sequence[str] | None = None,
               ports: tuple[int | None, int | None] = (None, None)) -> Sinks:
    """A stream for run ``run`` writing to ``record`` (.rrd), to a new viewer (``live``:
    ``start_live(*ports)``, its address printed) and to the running viewers at ``viewer``
    (rerun+http://.../proxy URLs). With none of them, nothing is kept. The Recorder sends
    the blueprint.
    """
    viewers = [viewer] if isinstance(viewer, str) else list(viewer or [])
    enabled = record is not None or live or bool(viewers)
    stream = rr.RecordingStream(APP_ID, recording_id=run or None, default_enabled=enabled)
    stream.send_recording_name(run or APP_ID)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    out = Sinks(stream, record)
    if record is not None:  # its directory exists (checked by options.check_record)
        sinks.append(rr.FileSink(str(record)))
    if live:
        started = start_live(*ports)
        out.viewers.append(started.process)
        out.web = started.web
        out.urls.append(started.url)
        print(started.notice(), file=sys.stderr)
    out.urls += viewers
    sinks += [rr.GrpcSink(url) for url in out.urls]
    if sinks:
        stream.set_sinks(*sinks)
    return out
