"""Screenshots of a recording in the real Rerun viewer, headless (needs a Vulkan driver,
e.g. Mesa's software one: apt-get install mesa-vulkan-drivers libvulkan1).

Uses rerun.experimental.ViewerClient (unstable API in rerun 0.41).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from rerun.experimental import ViewerClient

from viz.sinks import free_port, proxy_url


def screenshot(rrd: Path, out: Path, step: int | None = None, size: str = "1400x900",
               settle: float = 2.0, timeout: float = 60.0) -> Path:
    """Open ``rrd`` in a headless viewer on 127.0.0.1, pause at ``step`` (default: the
    last), and write the whole viewer as the PNG ``out``."""
    port = free_port()
    log = (out.parent / f"{out.stem}.viewer.log").open("wb")
    viewer = subprocess.Popen(
        ["rerun", "--headless", "--bind", "127.0.0.1", "--port", str(port),
         "--hide-welcome-screen", "--window-size", size],
        env=os.environ | {"RERUN_APP_ONLY": "true"}, stdout=log, stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        client = _connect(proxy_url(port), viewer, time.monotonic() + timeout)
        client.open(str(rrd))
        deadline = time.monotonic() + timeout
        while True:
            state = client.get_state()
            steps = [t for r in state.recordings for t in r.timelines if t.name == "step"]
            if steps and steps[0].end is not None and not state.loading:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"the viewer did not load {rrd}")
            time.sleep(0.2)
        at = int(steps[0].end or 0) if step is None else step
        client.set_time("step", sequence=at, play_state="paused")
        time.sleep(settle)
        out.write_bytes(client.take_screenshot())
    finally:
        viewer.terminate()
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()
        log.close()
    return out


def _connect(url: str, viewer: subprocess.Popen[bytes], deadline: float) -> ViewerClient:
    while True:
        if viewer.poll() is not None:
            raise RuntimeError(f"the viewer exited with status {viewer.returncode} "
                               "(no Vulkan driver? see its .viewer.log)")
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            return client
        except Exception:  # not listening yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
