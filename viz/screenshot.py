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

from rangeswarm.viz.sinks import free_port, proxy_url, start_viewer, stop_viewer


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
        except Exception as exc:  # the viewer may have died after it connected
            if _exited(viewer, EXIT_WAIT):
                raise ViewerFailed(_failure(viewer, log, "after it connected")) from exc
            raise
        finally:
            stop_viewer(viewer)


class ViewerFailed(RuntimeError):
    """The headless viewer exited (most often: it found no Vulkan driver)."""


NO_VULKAN = "no Vulkan driver? apt-get install mesa-vulkan-drivers libvulkan1"
EXIT_WAIT = 5.0  # seconds for a viewer whose link broke to be seen exiting


def _exited(viewer: subprocess.Popen[bytes], wait: float) -> bool:
    try:
        viewer.wait(wait)
    except subprocess.TimeoutExpired:
        return False
    return True


def _failure(viewer: subprocess.Popen[bytes], log: Path, when: str = "") -> str:
    """One line: the viewer's exit status and the likely cause (its render context panic
    quoted when the log has it)."""
    try:
        panic = next((line.strip() for line in log.read_text(errors="replace").splitlines()
                      if "panicked at" in line), "")
    except OSError:
        panic = ""
    return (f"the viewer exited with status {viewer.returncode}{' ' + when if when else ''}"
            f"{f' ({panic})' if panic else ''} ({NO_VULKAN}); its output: {log}")


def _connect(url: str, viewer: subprocess.Popen[bytes], deadline: float,
             log: Path) -> ViewerClient:
    while True:
        if viewer.poll() is not None:
            raise ViewerFailed(_failure(viewer, log))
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
