"""Figures for papers: `swarm figures` of 32 and 500 agents and `swarm plot` of a 15-point
sweep keep their axes' share of the canvas, no legend grows with the team, colours do not
repeat, the time axes stop at consensus plus a margin, and several runs compare."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from matplotlib.figure import Figure
from viz_support import paper_run

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import save_run
from rangeswarm.study.generate import random_scenario
from rangeswarm.study.stress import StressConfig, run_points, write_outputs
from rangeswarm.viz.palette import FEW, agent_colors

AGENTS_15 = (4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 16, 18, 20, 24)


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[dict[str, Any]]]:
    """What each figure looked like when it was saved (axes in figure fractions)."""
    seen: list[dict[str, Any]] = []
    original = Figure.savefig

    def spy(self: Figure, fname: Any, *args: Any, **kw: Any) -> Any:
        result = original(self, fname, *args, **kw)  # drawn: the layout is final
        axes = [a for a in self.axes if a.get_visible() and a.get_label() != "<colorbar>"]
        boxes = [a.get_position() for a in axes]
        fname = getattr(fname, "name", fname)  # an atomic write's file is named as its path
        seen.append({"name": Path(str(fname)).stem, "file": Path(str(fname)),
                     "size": tuple(self.get_size_inches()), "boxes": boxes,
                     "legend": [len(leg.get_texts()) for leg in
                                [a.get_legend() for a in axes] + list(self.legends)
                                if leg is not None],
                     "xlim": [a.get_xlim() for a in axes]})
        return result

    monkeypatch.setattr(Figure, "savefig", spy)
    yield seen


def check_canvas(seen: list[dict[str, Any]], names: set[str]) -> None:
    """Every figure: its axes fill at least half of the canvas, none is squashed, the
    canvas is no strip, and no legend has an entry per agent."""
    assert {s["name"] for s in seen} >= names
    for s in seen:
        w, h = s["size"]
        assert max(w / h, h / w) < 3.2, f"{s['name']}: a {w:.1f} x {h:.1f} in strip"
        share = sum(b.width * b.height for b in s["boxes"])
        assert share >= 0.45, f"{s['name']}: the axes fill {share:.0%} of the canvas"
        for b in s["boxes"]:
            assert b.width * b.height >= 0.12 and min(b.width, b.height) >= 0.25, \
                f"{s['name']}: an axes squashed to {b.width:.2f} x {b.height:.2f}"
        assert all(n <= FEW for n in s["legend"]), f"{s['name']}: legend of {s['legend']}"


@pytest.mark.parametrize(("agents", "steps"), [(32, 100), (500, 20)])
def test_figures_of_large_teams_keep_their_axes(agents: int, steps: int, tmp_path: Path,
                                                 saved: list[dict[str, Any]],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    scenario = random_scenario(agents, seed=1, schedule="random:1-4", policy="safe",
                               steps=steps)
    save_run(simulate(scenario), tmp_path)
    assert main(["figures", str(tmp_path)]) == 0
    check_canvas(saved, {"trajectories", "topology", "x", "y", "ranges", "instants", "energy"})
    for s in saved:  # the agents' colours are drawn (16 of them, evenly sampled)
        if s["name"] in ("trajectories", "topology"):
            image = matplotlib.image.imread(s["file"])[..., :3].reshape(-1, 3)
            sample = agent_colors(agents)[:: agents // 16][:16] / 255.0
            near = (np.abs(image[:, None, :] - sample[None, :, :]) < 0.035).all(axis=2)
            drawn = int(near.any(axis=0).sum())
            assert drawn >= 14, f"{s['name']}: {drawn} of 16 sampled agent colours drawn"


def test_agent_colours_do_not_repeat() -> None:
    for n in (4, 10, 11, 32, 500, 1000):
        colours = agent_colors(n)
        assert colours.shape == (n, 3)
        assert len(np.unique(colours, axis=0)) >= min(n, 0.75 * n)  # 8-bit steps
    np.testing.assert_array_equal(agent_colors(4), agent_colors(10)[:4])


def test_time_axes_stop_at_consensus_plus_a_margin(tmp_path: Path,
                                                   saved: list[dict[str, Any]]) -> None:
    trace = paper_run(tmp_path)  # alg1: consensus at step 68 of 400
    c = trace.summary()["consensus_step"]
    assert c is not None and c < trace.steps / 3
    assert main(["figures", str(tmp_path), "--format", "png,svg", "--dpi", "60"]) == 0
    x = next(s for s in saved if s["name"] == "x" and s["file"].suffix == ".png")
    end = x["xlim"][0][1]
    assert (c + 10) * trace.scenario.T <= end <= 1.3 * c * trace.scenario.T * 1.06
    png = matplotlib.image.imread(tmp_path / "figures" / "x.png")
    assert png.shape[1] == round(x["size"][0] * 60)
    assert (tmp_path / "figures" / "x.svg").read_bytes().find(b"<svg") >= 0
    saved.clear()
    assert main(["figures", str(tmp_path), "--full-horizon", "--out", str(tmp_path / "f"),
                 "--dpi", "30"]) == 0
    x = next(s for s in saved if s["name"] == "x")
    assert x["xlim"][0][1] >= trace.steps * trace.scenario.T


def test_compare_several_runs(tmp_path: Path, saved: list[dict[str, Any]],
                              capsys: pytest.CaptureFixture[str]) -> None:
    runs = [tmp_path / p for p in ("fixed", "safe", "alg1")]
    for run in runs:
        assert main(["simulate", "paper", "--policy", run.name, "--out", str(run),
                     "--no-record", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["figures", *map(str, runs), "--compare", "--out", str(tmp_path / "cmp"),
                 "--format", "png,pdf"]) == 0
    assert capsys.readouterr().out.split() == [str(tmp_path / "cmp" / f"compare.{f}")
                                               for f in ("png", "pdf")]
    check_canvas(saved, {"compare"})
    assert len(saved[0]["boxes"]) == 4
    assert main(["figures", str(runs[0]), "--compare"]) == 2
    assert capsys.readouterr().err.strip() == "swarm: error: --compare: give two runs or more"
    with pytest.raises(SystemExit) as exit_:
        main(["figures", str(runs[0]), "--dpi", "0"])
    assert exit_.value.code == 2 and "--dpi" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sweep15(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep15")
    points = [StressConfig(n, 3, "random:1-4", ("fixed", "safe"), 30, 2) for n in AGENTS_15]
    write_outputs(run_points(points), out, axes=("agents",))
    return out


def test_plot_of_a_15_point_sweep(sweep15: Path, tmp_path: Path, saved: list[dict[str, Any]],
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(sweep15), "--out", str(tmp_path), "--format", "png"]) == 0
    written = {Path(p).stem for p in capsys.readouterr().out.split()}
    lines = {"energy_median-vs-agents", "consensus_rate-vs-agents", "lossy_share-vs-agents",
             "vs_fixed_median-vs-agents"}
    assert lines <= written
    check_canvas(saved, lines | {"energy", "lossy", "consensus", "stress"})
    energy = next(s for s in saved if s["name"] == "energy_median-vs-agents")
    low, high = energy["xlim"][0]
    assert low <= AGENTS_15[0] and high >= AGENTS_15[-1]  # a numeric axis, not 0..14


def test_plot_picks_up_interval_columns(sweep15: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from rangeswarm.viz.sweepplot import interval, metrics, sweep_of

    doc = json.loads((sweep15 / "stress.json").read_text())
    for row in doc["policies"]:  # columns another version may add
        row |= {"time_median": 1.0 + row["agents"], "time_median_lo": 0.5 + row["agents"],
                "time_median_hi": 2.0 + row["agents"]}
    (tmp_path / "stress.json").write_text(json.dumps(doc))
    sweep = sweep_of(doc, "t")
    assert "time_median" in metrics(sweep)
    assert interval(sweep, "time_median")[:2] == ("time_median_lo", "time_median_hi")
    assert interval(sweep, "energy_median")[:2] == ("energy_q25", "energy_q75")
    assert main(["plot", str(tmp_path), "--metric", "time_median", "--format", "svg"]) == 0
    assert (tmp_path / "plots" / "time_median-vs-agents.svg").is_file()
    for bad in (["--metric", "nope"], ["--x", "schedule"], ["--x", "agents", "--metric",
                                                              "lossy_share,nope"]):
        assert main(["plot", str(tmp_path), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("swarm: error:") and err.count("\n") == 1
