"""The real Rerun viewer shows the swarm: headless, software Vulkan (mesa-vulkan-drivers).

The native viewer's tests need a Vulkan driver (marked ``system("vulkan")``: skipped without
one, naming the packages, unless RANGESWARM_REQUIRE_SYSTEM=1 as in .ci/run); the web viewer
needs none.
"""

from __future__ import annotations

import argparse
import re
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import matplotlib.image
import numpy as np
import psutil
import pytest
from machine import wait_for
from viz_support import paper_run

import rangeswarm.viz.screenshot
import rangeswarm.viz.sinks
from rangeswarm.cli.main import main
from rangeswarm.spec.scenario import load, to_toml
from rangeswarm.viz.commands import record_trace
from rangeswarm.viz.recorder import Recorder, agent_colors
from rangeswarm.viz.screenshot import (
    ViewerFailed,
    capture,
    headless_viewer,
    screenshot,
    wait_loaded,
)
from rangeswarm.viz.sinks import free_port, open_sinks, stop_viewer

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
    sends = screenshot(rrd, tmp_path / "instants.png", step=30,
                       view="transmission instants, last 100 steps (row = agent)")
    assert matplotlib.image.imread(whole).shape[:2] == (900, 1400)
    shown, nothing = colour_counts(swarm), colour_counts(blank)
    assert min(shown) > 500, f"agent colours missing from the world view: {shown}"
    assert max(nothing) < 50, f"the empty recording shows agent colours: {nothing}"
    marks = colour_counts(sends)  # every agent transmits at every step: 31 markers a row
    assert min(marks) > 200, f"agent colours missing from the instants' view: {marks}"
    # the empty recording's view holds the grey grid and scale only; the run's is coloured
    chroma = [float(np.ptp(matplotlib.image.imread(f)[..., :3], axis=-1).mean())
              for f in (swarm, blank)]
    assert chroma[0] > 0.005 and chroma[0] > 10 * chroma[1], chroma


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

    monkeypatch.setattr(rangeswarm.viz.screenshot, "start_viewer", dying_viewer)
    monkeypatch.setattr(rangeswarm.viz.screenshot, "_connect", lambda *a: Connected())
    with pytest.raises(ViewerFailed) as failed:
        screenshot(tmp_path / "any.rrd", tmp_path / "shot.png")
    message = str(failed.value)
    assert "status 101 after it connected" in message and "Failed to get render context" in message
    assert "no Vulkan driver? apt-get install mesa-vulkan-drivers libvulkan1" in message
    assert "\n" not in message


def page_answers(url: str, promised: float = 30.0) -> bool:
    """Whether ``url`` answers HTTP 200 within ``generous(promised)`` seconds."""
    def ok() -> bool:
        try:
            with urllib.request.urlopen(url, timeout=5) as page:
                return bool(page.status == 200)
        except OSError:
            return False
    return wait_for(ok, promised)


def test_run_live_prints_the_viewer_address_on_fixed_ports_and_how_to_stop_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """`swarm run --live` without a display: the launcher starts the web viewer on the
    ports asked for (an SSH tunnel's), prints its address and process on this terminal (not
    only in the observer's log), and the observer streams to it."""
    monkeypatch.delenv("DISPLAY", raising=False)
    web, grpc = free_port(), free_port()
    path = tmp_path / "short.toml"
    path.write_text(to_toml(replace(load("paper"), steps=30)))
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet", "--no-record",
                 "--live", "--web-port", str(web), "--viewer-port", str(grpc)]) == 0
    err = capsys.readouterr().err
    notice = [line for line in err.splitlines() if line.startswith("viz: web viewer at ")]
    assert len(notice) == 1, err
    want = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    match = re.fullmatch(rf"viz: web viewer at {re.escape(want)} \(rerun process (\d+) goes "
                         r"on after the run: kill (\d+) to stop it\)", notice[0])
    assert match is not None and match.group(1) == match.group(2), notice[0]
    (viewer,) = [p for p in rangeswarm.viz.sinks.LIVE if p.pid == int(match.group(1))]
    try:
        assert viewer.poll() is None and page_answers(f"http://127.0.0.1:{web}/")
        cmdline = " ".join(psutil.Process(viewer.pid).cmdline())
        assert f"--port {grpc} --web-viewer-port {web}" in cmdline
        observer = (tmp_path / "run" / "logs" / "observer.log").read_text()
        assert "Traceback" not in observer
    finally:
        stop_viewer(viewer)  # kill PID, as the notice says
        rangeswarm.viz.sinks.LIVE.remove(viewer)
    assert viewer.returncode is not None


def test_a_live_port_in_use_is_one_line_and_exit_2(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["simulate", "paper", "--out", str(tmp_path / "run"), "--quiet",
                     "--no-record", "--live", "--web-port", str(port)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarm: error: --web-port {port}: cannot listen there on "
                          "127.0.0.1") and "\n" not in err
    with pytest.raises(SystemExit) as bad:  # argparse: out of range
        main(["simulate", "paper", "--live", "--viewer-port", "70000"])
    assert bad.value.code == 2
    assert "--viewer-port: expected a port in 1..65535, got 70000" in capsys.readouterr().err
