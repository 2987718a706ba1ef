"""What the live viewer shows: team and spread colours that read on a light and a dark
theme, the spread on a log scale, legends only for few agents, labels only while agents
are apart, and a grid with a scale bar in the swarm view."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from rerun.chunk import RrdReader
from test_viz_recording import blueprint_views, entity_rows
from viz_support import paper_run

from rangeswarm.study.generate import random_scenario
from rangeswarm.viz.commands import record_trace
from rangeswarm.viz.palette import FEW
from rangeswarm.viz.recorder import LOG_FLOOR, labels_shown, round_step, world_grid

WHITE, DARK = 255.0, 20.0  # the light theme's background, and about the dark one's


def static(rrd: Path, entity: str, component: str) -> list[Any]:
    """The static value of ``component`` of ``entity``."""
    for chunk in RrdReader(rrd).stream().collect().stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and component in batch.schema.names \
                and "step" not in batch.schema.names:
            value: list[Any] = batch.column(component).to_pylist()[0]
            return value
    raise AssertionError(f"no static {component} on {entity}")


def luminance(packed: int) -> float:
    r, g, b = (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def record(tmp_path: Path, steps: int = 150) -> tuple[Any, Path]:
    trace = paper_run(tmp_path, steps=steps)
    options = argparse.Namespace(record=None, no_record=False, live=False, viewer=None)
    rrd = record_trace(trace, "live", options, tmp_path)
    assert rrd is not None
    return trace, rrd


def test_team_and_spread_colours_read_on_light_and_dark(tmp_path: Path) -> None:
    trace, rrd = record(tmp_path)
    n = trace.scenario.n
    team = static(rrd, "/series/energy", "SeriesLines:colors")[n]
    lines = [team, *static(rrd, "/series/fixed", "SeriesLines:colors"),
             *static(rrd, "/series/spread", "SeriesLines:colors"),
             *static(rrd, "/series/log_spread", "SeriesLines:colors")]
    for packed in lines:
        assert 50.0 <= luminance(packed) <= 180.0, f"{packed:#010x} is lost on a theme"
        assert abs(WHITE - luminance(packed)) > 70 and abs(luminance(packed) - DARK) > 40


def test_the_spread_is_plotted_on_a_log_scale(tmp_path: Path) -> None:
    trace, rrd = record(tmp_path)
    logs = dict(entity_rows(rrd, "/series/log_spread", "Scalars:scalars"))
    assert sorted(logs) == list(range(trace.steps))
    tol = trace.scenario.tolerance
    want = np.maximum(np.log10(np.maximum(trace.spread()[:trace.steps], 1e-300)),
                      np.log10(tol) - LOG_FLOOR)
    got = np.array([logs[k] for k in range(trace.steps)])
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], np.log10(tol))
    assert got[0, 0] > np.log10(tol) > got[-1, 0]  # the paper's run reaches consensus
    views = {v.origin: v.name for v in blueprint_views(trace.scenario)}
    assert "log10" in views["series/log_spread"]


def test_labels_show_while_agents_are_apart(tmp_path: Path) -> None:
    trace, rrd = record(tmp_path)
    shown = dict(entity_rows(rrd, "/world/agents", "Points2D:show_labels"))
    assert shown[0] == [True]
    c = trace.summary()["consensus_step"]
    assert c is not None and all(shown[k] == [False] for k in range(c, trace.steps + 1))
    many = np.random.default_rng(0).uniform(0, 50, size=(3, FEW * 3, 2))
    assert not labels_shown(many, 50.0).any()  # too many agents: never
    apart = np.array([[[0.0, 0.0], [10.0, 0.0]], [[0.0, 0.0], [0.1, 0.0]]])
    assert labels_shown(apart, 10.0).tolist() == [True, False]


def test_legends_stop_above_a_few_agents() -> None:
    def legends(n: int) -> dict[str, list[bool]]:
        views = blueprint_views(random_scenario(n, seed=1))
        out = {}
        for v in views:
            legend = v.properties.get("PlotLegend")
            if legend is not None and v.origin in ("series/range", "series/energy"):
                out[v.origin] = legend.visible.as_arrow_array().to_pylist()
        return out

    assert legends(FEW) == {"series/range": [True], "series/energy": [True]}
    assert legends(FEW + 1) == {"series/range": [False], "series/energy": [False]}


def test_the_swarm_view_has_a_grid_and_a_scale_bar(tmp_path: Path) -> None:
    trace, rrd = record(tmp_path, steps=20)
    strips = np.array(static(rrd, "/world/grid", "LineStrips2D:strips"), dtype=float)
    labels = static(rrd, "/world/ticks", "Points2D:labels")
    assert len(strips) == len(labels) and labels[-1].startswith("scale ")
    _, _, _, step = world_grid(trace.scenario)
    assert float(labels[-1].split()[-1]) == step
    pos = trace.scenario.positions()
    xs = sorted(s[0][0] for s, label in zip(strips, labels, strict=True)
                if label.startswith("x="))
    assert xs[0] <= pos[:, 0].min() and xs[-1] >= pos[:, 0].max()
    assert np.allclose(np.diff(xs), step)
    for extent in (0.37, 3.0, 42.0, 9000.0):
        s = round_step(extent)
        mantissa = s / 10 ** np.floor(np.log10(s))
        assert round(mantissa, 9) in (1.0, 2.0, 5.0) and 3 <= extent / s <= 12
