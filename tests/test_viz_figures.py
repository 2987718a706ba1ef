"""The paper's figures of a run: written, decodable, and showing every agent's curve."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from viz_support import paper_run

from rangeswarm.cli.main import main
from rangeswarm.runs.trace import save_run
from rangeswarm.viz.commands import record_trace
from rangeswarm.viz.figures import FIGURES, load_trace
from rangeswarm.viz.recorder import agent_colors


def colour_pixels(png: Path, rgb: np.ndarray, tol: float = 0.06) -> int:
    """How many pixels of ``png`` are within ``tol`` of the colour ``rgb`` (0..255)."""
    image = matplotlib.image.imread(png)[..., :3]
    return int(np.sum(np.all(np.abs(image - rgb / 255.0) < tol, axis=-1)))


def check_figures(out: Path, agents: int) -> None:
    for name in FIGURES:
        png = out / f"{name}.png"
        image = matplotlib.image.imread(png)
        assert image.shape[0] > 300 and image.shape[1] > 300
        assert image[..., :3].std() > 0.05, f"{name}.png is nearly blank"
        for rgb in agent_colors(agents):
            assert colour_pixels(png, rgb) > 30, f"{name}.png lacks the colour {rgb}"


def test_figures_of_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paper_run(tmp_path)
    assert main(["figures", str(tmp_path)]) == 0
    written = capsys.readouterr().out.split()
    assert written == [str(tmp_path / "figures" / f"{n}.png") for n in FIGURES]
    check_figures(tmp_path / "figures", 4)


def test_figures_of_a_partial_run_from_its_recording_alone(tmp_path: Path) -> None:
    trace = paper_run(tmp_path / "full")
    part = tmp_path / "part"
    cut = type(trace)(scenario=trace.scenario, positions=trace.positions[:51],
                      **{k: v[:50] for k, v in trace.arrays().items() if k != "positions"})
    save_run(cut, part)
    options = argparse.Namespace(record=None, no_record=False, live=False, viewer=None)
    record_trace(cut, "part", options, part)
    (part / "trace.npz").unlink()
    assert load_trace(part).steps == 50
    assert main(["figures", str(part), "--out", str(tmp_path / "figs")]) == 0
    check_figures(tmp_path / "figs", 4)


def test_figures_need_a_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["figures", str(tmp_path / "nope")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_figures_and_review_of_a_stress_directory_say_what_it_is(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "st"
    assert main(["stress", "--agents", "4", "--trials", "3", "--steps", "50", "--quiet",
                 "--out", str(out)]) == 0
    lossy = sorted((out / "reproducers").glob("*.toml"))
    capsys.readouterr()
    for command in ("figures", "review"):
        assert main([command, str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"swarm: error: {out}: a stress directory (stress.json), not a "
                              f"run directory: plot it with `swarm plot {out}`")
        assert len(err.splitlines()) == 1
        if lossy:
            assert f"`swarm simulate {lossy[0]}`" in err
    assert not (out / "figures").exists()
    (tmp_path / "empty").mkdir()
    assert main(["figures", str(tmp_path / "empty")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"swarm: error: {tmp_path / 'empty'}: not a run directory (no trace.npz, steps.bin or "
        "session.rrd)")


def test_instants_mark_every_transmission_of_every_agent() -> None:
    """The instants figure draws agent i's transmissions at their times, and its row
    names their count, for a team that chooses its own instants (a send policy)."""
    import dataclasses

    from rangeswarm.engine.sim import simulate
    from rangeswarm.study.generate import random_scenario
    from rangeswarm.viz.figures import MARGIN, instants, view

    s = dataclasses.replace(random_scenario(5, seed=3, policy="safe", steps=60),
                            send_policy="selftriggered")
    trace = simulate(s)
    v = view(trace, MARGIN)
    ax = instants(v).axes[0]
    sent = trace.sent[: v.k]
    lines = [line for line in ax.get_lines() if line.get_marker() == "|"]
    assert len(lines) == s.n
    for i, line in enumerate(lines):
        np.testing.assert_array_equal(line.get_xdata(), np.flatnonzero(sent[:, i]) * s.T)
        np.testing.assert_array_equal(line.get_ydata(), np.full(int(sent[:, i].sum()), i))
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == [f"{name} ({int(c)})" for name, c in zip(s.names(), sent.sum(axis=0),
                                                              strict=True)]
    assert f"{int(sent.sum())} in all, sends selftriggered" in ax.get_title()
