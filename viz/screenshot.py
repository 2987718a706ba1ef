"""Screenshots of recordings in the real Rerun viewer, headless (needs a Vulkan driver, e.g.
Mesa's software one: apt-get install mesa-vulkan-drivers libvulkan1).

Uses rerun.experimental.ViewerClient (unstable API in rerun 0.41).
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rerun.experimental import ViewerClient

from viz.sinks import free_port, proxy_url, start_viewer, stop_viewer


@contextmanager
def headless_viewer(log: Path, size: str = "1400x900",
                    timeout: float = 60.0) -> Iterator[tuple[ViewerClient, str]]:
    """A headless viewer on 127.0.0.1 (its output in ``log``): its client and proxy URL."""
    port = free_port()
    with log.open("wb") as sink:
        viewer = start_viewer("--headless", "--port", str(port), "--hide-welcome-screen",
                              "--window-size", size, log=sink)
        try:
            url = proxy_url(port)
            yield _connect(url, viewer, time.monotonic() + timeout, log), url
        finally:
            stop_viewer(viewer)


def _connect(url: str, viewer: subprocess.Popen[bytes], deadline: float,
             log: Path) -> ViewerClient:
    while True:
        if viewer.poll() is not None:
            raise RuntimeError(f"the viewer exited with status {viewer.returncode} (no Vulkan "
                               f"driver? apt-get install mesa-vulkan-drivers libvulkan1); "
                               f"its output: {log}")
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            return client
        except Exception:  # not listening yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def wait_loaded(client: ViewerClient, timeout: float = 60.0) -> int:
    """Until the active recording has a ``step`` timeline and nothing loads; its last step."""
    deadline = time.monotonic() + timeout
    while True:
        state = client.get_state()
        ends = [t.end for r in state.recordings for t in r.timelines
                if t.name == "step" and t.end is not None]
        if ends and not state.loading:
            return int(max(ends))
        if time.monotonic() > deadline:
            raise TimeoutError("the viewer shows no recording with a step timeline")
        time.sleep(0.2)


def capture(client: ViewerClient, out: Path, step: int, view: str | None = None,
            settle: float = 1.5) -> Path:
    """Pause at ``step`` and write the whole viewer, or the view named ``view``, to ``out``."""
    client.set_time("step", sequence=step, play_state="paused")
    time.sleep(settle)
    view_id = None
    if view is not None:
        ids = [v.view_id for v in client.get_state().views if v.name == view]
        if not ids:
            raise LookupError(f"no view named {view!r}")
        view_id = ids[0]
    out.write_bytes(client.take_screenshot(view_id))
    return out


def screenshot(rrd: Path, out: Path, step: int | None = None, view: str | None = None,
               size: str = "1400x900") -> Path:
    """Open ``rrd`` in a headless viewer and write its screenshot at ``step`` (default: the
    last) as the PNG ``out``."""
    with headless_viewer(out.with_suffix(".viewer.log"), size) as (client, _):
        client.open(str(rrd))
        last = wait_loaded(client)
        return capture(client, out, last if step is None else step, view)
