"""swarm plot DIR: the figures of a stress run, from its stress.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rangeswarm.cli.main import main
from rangeswarm.study.stress import StressConfig, run_points, write_outputs
from rangeswarm.viz.stressplot import load_stress

pytestmark = pytest.mark.stress


@pytest.fixture(scope="module")
def stress_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("stress")
    points = [StressConfig(5, 8, s, ("fixed", "safe"), 40, 3) for s in ("sync", "periodic:1-4")]
    write_outputs(run_points(points), out, axes=("schedule",))
    return out


def test_plot_writes_png_pdf_svg(stress_dir: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(stress_dir)]) == 0
    listed = capsys.readouterr().out.split()
    names = {"energy", "lossy", "consensus", "stress"}
    assert {Path(p).name for p in listed} == {f"{n}.{f}" for n in names for f in ("png", "pdf")}
    for p in listed:
        head = Path(p).read_bytes()[:8]
        assert head.startswith(b"\x89PNG" if p.endswith(".png") else b"%PDF")
    assert main(["plot", str(stress_dir), "--out", str(tmp_path / "svg"), "--format", "svg"]) == 0
    assert b"<svg" in (tmp_path / "svg" / "stress.svg").read_bytes()[:400]


def test_plotted_shares_are_those_of_the_trials(stress_dir: Path) -> None:
    data = load_stress(stress_dir)
    assert data.labels == ["schedule=sync", "schedule=periodic:1-4"]
    trials = json.loads((stress_dir / "stress.json").read_text())["trials"]
    for (point, policy), cell in data.cells.items():
        rows = [t for t in trials if t["point"] == point and t["policy"] == policy]
        assert cell.energy == [t["energy"] for t in rows]
        assert cell.lossy == sum(t["lost_edges"] > 0 for t in rows) / len(rows)
        assert cell.consensus == sum(t["consensus_step"] is not None for t in rows) / len(rows)
    assert data.cells[(0, "fixed")].lossy > 0 or data.cells[(1, "fixed")].lossy > 0


def test_a_stress_json_without_a_grid_is_one_point(tmp_path: Path) -> None:
    doc = {"config": {"agents": 4, "trials": 2, "schedule": "sync", "steps": 9, "seed": 0},
           "trials": [{"policy": "safe", "energy": 2.0, "lost_edges": 0, "consensus_step": 3},
                      {"policy": "safe", "energy": 4.0, "lost_edges": 1,
                       "consensus_step": None}]}
    (tmp_path / "stress.json").write_text(json.dumps(doc))
    data = load_stress(tmp_path)
    assert data.labels == ["all"] and data.cells[(0, "safe")].lossy == 0.5
    assert main(["plot", str(tmp_path), "--format", "png"]) == 0


@pytest.mark.parametrize("content", [None, "{not json", '{"trials": []}', '{"trials": [{}]}'])
def test_bad_directories_are_one_line_exit_2(content: str | None, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    if content is not None:
        (tmp_path / "stress.json").write_text(content)
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarm: error:") and err.count("\n") == 1, err
