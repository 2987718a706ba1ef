"""swarm stress parameter grids: --param and sweep files, tidy trials.csv, point validation."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rangeswarm.cli.main import main
from rangeswarm.study.stress import (
    TRIAL_COLUMNS,
    StressConfig,
    run_points,
    run_stress,
    tidy_rows,
    trial_scenario,
)
from rangeswarm.study.sweep import SweepError, build_sweep, from_options, parse_param

pytestmark = pytest.mark.stress
BASE = ["stress", "--trials", "6", "--steps", "40", "--seed", "7", "--quiet"]


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def stress(tmp_path: Path, name: str, *args: str) -> tuple[int, Path]:
    out = tmp_path / name
    return main([*BASE, "--out", str(out), *args]), out


def test_param_grid_rows_equal_single_runs_of_each_point(tmp_path: Path) -> None:
    code, out = stress(tmp_path, "grid", "--agents", "5", "--policies", "lemma,safe",
                       "--param", "gamma=0.5,2", "--param", "schedule=sync,random:1-4")
    assert code == 0
    rows = read_csv(out / "trials.csv")
    assert list(rows[0]) == list(TRIAL_COLUMNS)
    assert len(rows) == 4 * 2 * 6  # points x policies x trials
    doc = json.loads((out / "stress.json").read_text())
    assert doc["sweep"]["axes"] == ["gamma", "schedule"]
    combos = [(p["gamma"], p["schedule"]) for p in doc["sweep"]["points"]]
    assert combos == [(0.5, "sync"), (0.5, "random:1-4"), (2.0, "sync"), (2.0, "random:1-4")]
    for point, (gamma, schedule) in enumerate(combos):
        alone = run_stress(StressConfig(5, 6, schedule, ("lemma", "safe"), 40, 7, gamma=gamma))
        mine = [r for r in rows if r["point"] == str(point)]
        assert {(r["gamma"], r["schedule"]) for r in mine} == {(str(gamma), schedule)}
        assert [float(r["energy"]) for r in mine] == [t.energy for t in alone.trials]
        assert [int(r["trial_seed"]) for r in mine] == [t.seed for t in alone.trials]
    assert len(read_csv(out / "summary.csv")) == 4 * 2


def test_sweep_file_equals_the_same_grid_on_the_command_line(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('trials = 6\nseed = 7\nsteps = 40\nagents = 4\npolicies = ["safe"]\n'
                     '[grid]\nalpha = [2, 3]\nloss = [0.0, 0.2]\n')
    code_f, from_file = stress(tmp_path, "file", "--sweep", str(sweep))
    code_c, from_cli = stress(tmp_path, "cli", "--agents", "4", "--policies", "safe",
                              "--param", "alpha=2,3", "--param", "loss=0,0.2")
    assert code_f == code_c == 0
    rows = read_csv(from_file / "trials.csv")
    for r in (*rows, *(cli := read_csv(from_cli / "trials.csv"))):
        r["reproducer"] = Path(r["reproducer"]).name  # the directories differ
    assert rows == cli
    assert {r["alpha"] for r in rows} == {"2.0", "3.0"}
    # alpha changes what the same ranges cost: point 1 (alpha 2, loss 0.2) vs 3 (alpha 3)
    assert rows[0]["energy"] != rows[2 * 6]["energy"]


def test_runs_concatenate_without_tagging(tmp_path: Path) -> None:
    _, a = stress(tmp_path, "a", "--agents", "4", "--policies", "lemma")
    _, b = stress(tmp_path, "b", "--policies", "lemma", "--param", "agents=5,6",
                  "--param", "crashes=0,1")
    ra, rb = read_csv(a / "trials.csv"), read_csv(b / "trials.csv")
    assert list(ra[0]) == list(rb[0]) == list(TRIAL_COLUMNS)
    assert {r["agents"] for r in ra + rb} == {"4", "5", "6"}


def test_loss_and_crash_parameters_reach_the_scenarios() -> None:
    cfg = StressConfig(6, 3, "sync", ("lemma",), 50, 1, loss=0.3, crashes=2, down=10)
    s = trial_scenario(cfg, 1)
    assert s.faults.loss == 0.3 and len(s.faults.crashes) == 2
    assert all(c.restart is None or c.restart == c.step + 10 for c in s.faults.crashes)
    assert trial_scenario(cfg, 1) == s  # drawn from the trial's seed
    plain = trial_scenario(replace(cfg, loss=0.0, crashes=0), 1)
    assert plain.agents == s.agents  # the faults leave positions, ranges and schedules
    dropped = run_points([cfg])[0]
    clean = run_points([replace(cfg, loss=0.0, crashes=0)])[0]
    assert [t.energy for t in dropped.trials] != [t.energy for t in clean.trials]


def test_batch_size_does_not_change_the_rows() -> None:
    points = [StressConfig(5, 9, "random:1-5", ("alg1", "safe"), 30, 2, gamma=g)
              for g in (0.7, 1.3)]
    assert tidy_rows(run_points(points, batch=250)) == tidy_rows(run_points(points, batch=4))


def test_parse_param_types() -> None:
    assert parse_param("gamma=0.5,1,2") == ("gamma", [0.5, 1.0, 2.0])
    assert parse_param("agents=4,8") == ("agents", [4, 8])
    assert parse_param("schedule=sync,random:1-3") == ("schedule", ["sync", "random:1-3"])
    for bad, words in [("agents=4.5", "integers"), ("gamma=x", "numbers"), ("gama=1", "unknown"),
                       ("gamma", "NAME=V1"), ("T=nan", "finite")]:
        with pytest.raises(SweepError, match=words):
            parse_param(bad)


def test_a_bad_point_is_an_error_before_any_work(monkeypatch: pytest.MonkeyPatch) -> None:
    import rangeswarm.study.stress as stress_mod

    def no_work(*_: Any, **__: Any) -> Any:
        raise AssertionError("simulated before validating every point")

    monkeypatch.setattr(stress_mod, "simulate_batch", no_work)
    base = {"agents": 5, "trials": 2, "steps": 10}
    with pytest.raises(SweepError, match=r"point 2 \(T=0.2\): T: the paper requires T < 1/N"):
        build_sweep(base, {"T": [0.05, 0.1, 0.2]})
    with pytest.raises(SweepError, match=r"point 1 \(alpha=5\): alpha: must lie in \[2, 4\]") \
            as refused:
        build_sweep(base, {"alpha": [2.0, 5.0]})
    assert "allow" not in str(refused.value)  # a stress run has no [allow] table to set
    with pytest.raises(SweepError, match=r"faults.loss"):
        build_sweep(base, {"loss": [1.0]})
    with pytest.raises(SweepError, match=r"crashes: at most N = 5"):
        build_sweep(base, {"crashes": [6]})
    with pytest.raises(SweepError, match=r"schedule kind 'weekly'"):
        build_sweep(base, {"schedule": ["sync", "weekly"]})
    with pytest.raises(SweepError, match=r"gamma: must be > 0"):
        build_sweep(base, {"gamma": [-1.0]})


@pytest.mark.parametrize(("sweep", "args", "words"), [
    ('trials = 2\nagents = 3\nsteps = 5\n[grid]\ngama = [1]\n', [], "grid.gama: unknown"),
    ('trials = 2\nagents = 3\nsteps = 5\ncolour = 1\n', [], "colour: unknown key"),
    ('trials = "2"\nagents = 3\n', [], "trials must be int"),
    ('trials = 2\nagents = 3\n[grid]\ngamma = 1.0\n', [], "grid.gamma: must be a non-empty"),
    ('trials = 2\nagents = 3\n[grid\n', [], "not valid TOML"),
    ("", ["--agents", "3", "--trials", "2", "--param", "T=0.5"], "T < 1/N"),
    ("", ["--agents", "3", "--trials", "2", "--param", "agents=3,4"], "also given as --agents"),
    ("", ["--trials", "2", "--param", "gamma=1", "--param", "gamma=2"], "given twice"),
    ("", ["--trials", "2"], "--agents: required"),
    ("", ["--agents", "3", "--trials", "2", "--param", "policy=safe,nonsense"], "nonsense"),
])
def test_cli_sweep_errors_are_one_line_exit_2(
    sweep: str, args: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if sweep:
        (tmp_path / "s.toml").write_text(sweep)
        args = ["--sweep", str(tmp_path / "s.toml"), *args]
    out = tmp_path / "out"
    code = main(["stress", "--steps", "5", "--quiet", "--out", str(out), *args]
                if not sweep else ["stress", "--quiet", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("swarm: error:") and err.count("\n") == 1, err
    assert words in err
    assert not out.exists()


def test_options_override_the_sweep_file_and_param_overrides_its_axis(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('trials = 3\nagents = 4\nsteps = 20\n[grid]\ngamma = [1, 2]\n')
    sweep = from_options({"agents": 6, "trials": None, "schedule": None, "steps": None,
                          "seed": None}, "safe", ["gamma=3"], str(f))
    assert [(p.agents, p.gamma, p.trials, p.policies) for p in sweep.points] == \
        [(6, 3.0, 3, ("safe",))]


def test_reproducers_of_faulty_points_replay_their_first_lost_edge(tmp_path: Path) -> None:
    from rangeswarm.runs.trace import load_run
    from rangeswarm.spec.scenario import load
    from rangeswarm.study.audit import Edge, first_lost_edge

    code, out = stress(tmp_path, "faults", "--agents", "5", "--policies", "lemma",
                       "--param", "loss=0.1,0.3", "--param", "crashes=1")
    assert code == 0
    lossy = [r for r in read_csv(out / "trials.csv") if r["reproducer"]]
    assert lossy, "delivery loss makes lemma lose edges here"
    for r in lossy[:3]:
        path = Path(r["reproducer"])
        assert f"-p{r['point']}-t{r['trial']}-lemma" in path.name
        s = load(path)
        assert s.faults.loss == float(r["loss"]) and len(s.faults.crashes) == 1
        run = tmp_path / f"replay-{path.stem}"
        assert main(["simulate", str(path), "--out", str(run), "--quiet", "--no-record"]) == 0
        edge = Edge(int(r["first_lost_step"]), int(r["first_lost_sender"]),
                    int(r["first_lost_receiver"]))
        assert first_lost_edge(load_run(run)) == edge


def test_workers_without_dask_is_one_line_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    code, out = stress(tmp_path, "w", "--agents", "3", "--workers", "2")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "rangeswarm[cluster]" in err, err
    assert not out.exists()


def test_trial_seeds_of_a_smaller_run_are_a_prefix() -> None:
    from rangeswarm.study.stress import trial_seeds

    for seed in (0, 1, 12345):
        full = trial_seeds(seed, 1000)
        assert [trial_seeds(seed, n) for n in (1, 7, 250)] == [full[:1], full[:7], full[:250]]
    cfg = StressConfig(4, 30, "sync", ("safe",), 10, 3)
    assert trial_scenario(cfg, 17) == trial_scenario(replace(cfg, trials=18), 17)
