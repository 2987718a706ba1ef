"""The real Rerun viewer shows the swarm: headless, software Vulkan (mesa-vulkan-drivers).

The native viewer's tests need a Vulkan driver (marked ``system("vulkan")``: skipped without
one, naming the packages, unless RANGESWARM_REQUIRE_SYSTEM=1 as in .ci/run); the web viewer
needs none.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from viz_support import paper_run

import viz.screenshot
from rangeswarm.cli import main
from rangeswarm.scenario import load
from viz.commands import record_trace
from viz.recorder import Recorder, agent_colors
from viz.screenshot import ViewerFailed, capture, headless_viewer, screenshot, wait_loaded
from viz.sinks import open_sinks, stop_viewer

pytestmark = pytest.mark.integration


def colour_counts(png: Path) -> list[int]:
    """Pixels close to each agent's colour, per agent."""
    image = matplotlib.image.imread(png)[..., :3]
    return [int(np.sum(np.all(np.abs(image - rgb / 255.0) < 0.08, axis=-1)))
            for rgb in agent_colors(4)]


@pytest.mark.system("vulkan")
def test_viewer_screenshot_shows_the_swarm(tmp_path: Path) -> None:
    trace = paper_run(tmp_path / "run", steps=60)
    options = argparse.Namespace(record=None, no_record=False, live=False, viewer=None)
    rrd = record_trace(trace, "shot", options, tmp_path / "run")
    assert rrd is not None
    empty = tmp_path / "empty.rrd"
    with open_sinks("empty", empty) as sinks:
        Recorder(sinks.stream, load("paper"), "empty").finish(None)

    whole = screenshot(rrd, tmp_path / "whole.png", step=12)
    swarm = screenshot(rrd, tmp_path / "swarm.png", step=12, view="swarm")
    blank = screenshot(empty, tmp_path / "empty.png", step=0, view="swarm")
    assert matplotlib.image.imread(whole).shape[:2] == (900, 1400)
    shown, nothing = colour_counts(swarm), colour_counts(blank)
    assert min(shown) > 500, f"agent colours missing from the world view: {shown}"
    assert max(nothing) < 50, f"the empty recording shows agent colours: {nothing}"
    brightness = matplotlib.image.imread(swarm)[..., :3].std()
    assert brightness > 3 * matplotlib.image.imread(blank)[..., :3].std()


@pytest.mark.system("vulkan")
def test_streaming_to_a_running_viewer(tmp_path: Path) -> None:
    with headless_viewer(tmp_path / "viewer.log") as (client, url):
        assert main(["simulate", "paper", "--out", str(tmp_path / "run"), "--quiet",
                     "--no-record", "--viewer", url]) == 0
        assert not (tmp_path / "run" / "session.rrd").exists()
        assert wait_loaded(client) == 400  # every step arrived, and r[K] at step K
        shot = capture(client, tmp_path / "live.png", 5, view="swarm")
    assert min(colour_counts(shot)) > 500


def test_live_without_display_serves_the_web_viewer(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    sinks = open_sinks("web", tmp_path / "w.rrd", live=True)
    try:
        assert sinks.web is not None and sinks.web.startswith("http://127.0.0.1:")
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(sinks.web, timeout=5) as page:
                    assert page.status == 200
                    break
            except OSError:
                assert time.monotonic() < deadline, "the web viewer never answered"
                time.sleep(0.3)
        sinks.close()
    finally:
        for viewer in sinks.viewers:
            stop_viewer(viewer)
        assert all(v.poll() is not None for v in sinks.viewers)


def test_a_viewer_dying_after_it_connected_is_reported_with_the_vulkan_hint(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without Vulkan the viewer may fall back to GL and panic after it connected: the
    broken link (ConnectionError) is reported as the viewer's failure, with the hint."""
    panic = "thread 'main' panicked at 'Failed to get render context'"

    def dying_viewer(*args: str, log: object) -> subprocess.Popen[bytes]:
        return subprocess.Popen([sys.executable, "-c", f"print({panic!r}); exit(101)"],
                                stdout=log, start_new_session=True)  # type: ignore[arg-type]

    class Connected:  # the client of a viewer that was up a moment ago
        def open(self, path: str) -> None:
            raise ConnectionError("transport error")

    monkeypatch.setattr(viz.screenshot, "start_viewer", dying_viewer)
    monkeypatch.setattr(viz.screenshot, "_connect", lambda *a: Connected())
    with pytest.raises(ViewerFailed) as failed:
        screenshot(tmp_path / "any.rrd", tmp_path / "shot.png")
    message = str(failed.value)
    assert "status 101 after it connected" in message and "Failed to get render context" in message
    assert "no Vulkan driver? apt-get install mesa-vulkan-drivers libvulkan1" in message
    assert "\n" not in message
