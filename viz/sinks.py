"""Where a recording goes: an .rrd file, a live viewer, a running viewer, or several at once.

Viewers are started as separate ``rerun`` processes bound to 127.0.0.1 (``rr.spawn`` and
``rr.serve_web_viewer`` listen on 0.0.0.0), in their own session so that they outlive the
recording process: the user closes them.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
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


def start_viewer(*args: str) -> subprocess.Popen[bytes]:
    """A ``rerun`` process with ``args``, detached from ours, its chatter discarded."""
    env = os.environ | {"RERUN_APP_ONLY": "true"}
    return subprocess.Popen(
        ["rerun", "--bind", "127.0.0.1", *args], env=env, start_new_session=True,
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )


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


def open_sinks(run: str, record: Path | None = None, live: bool = False,
               viewer: str | None = None) -> Sinks:
    """A stream for run ``run`` writing to ``record`` (.rrd), to a new viewer (``live``:
    native if DISPLAY is set, else the web viewer, its URL printed) and to the running
    viewer at ``viewer`` (a rerun+http://.../proxy URL). With none of them, nothing is kept.
    The Recorder sends the blueprint.
    """
    enabled = record is not None or live or bool(viewer)
    stream = rr.RecordingStream(APP_ID, recording_id=run or None, default_enabled=enabled)
    stream.send_recording_name(run or APP_ID)
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    out = Sinks(stream, record)
    if record is not None:
        record.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(record)))
    if live:
        port = free_port()
        if os.environ.get("DISPLAY"):
            out.viewers.append(start_viewer("--port", str(port)))
            print(f"viz: native viewer on {proxy_url(port)}", file=sys.stderr)
        else:
            web = free_port()
            out.viewers.append(start_viewer("--serve-web", "--port", str(port),
                                            "--web-viewer-port", str(web)))
            out.web = web_url(web, port)
            print(f"viz: web viewer at {out.web} (rerun process {out.viewers[-1].pid} keeps "
                  "serving after the run: kill it when done)", file=sys.stderr)
        out.urls.append(proxy_url(port))
    if viewer:
        out.urls.append(viewer)
    sinks += [rr.GrpcSink(url) for url in out.urls]
    if sinks:
        stream.set_sinks(*sinks)
    return out
