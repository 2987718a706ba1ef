"""Studies that scale with N: zipped axes, T and K relative to the team, every scenario
option on `swarm stress`, labels without redundant tokens; rs.stress_trials gives the
command's rows (one implementation, rangeswarm.study)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

import rangeswarm as rs
from rangeswarm.cli.main import main
from rangeswarm.study.generate import consensus_time
from rangeswarm.study.relative import Relative, parse_relative
from rangeswarm.study.stress import StressConfig, run_stress, tidy_rows
from rangeswarm.study.sweep import SweepError, from_options

pytestmark = pytest.mark.stress
BASE = ["stress", "--trials", "4", "--seed", "3", "--quiet"]


def rows(out: Path, name: str) -> list[dict[str, str]]:
    with (out / name).open() as f:  # after the provenance line
        table = list(csv.DictReader(line for line in f if not line.startswith("#")))
    for r in table:
        if r.get("reproducer"):
            r["reproducer"] = Path(r["reproducer"]).name  # under the run's own directory
    return table


def stress(tmp_path: Path, name: str, *args: str) -> Path:
    out = tmp_path / name
    assert main([*BASE, "--out", str(out), *args]) == 0
    return out


def sweep(**options: object) -> object:
    zips = options.pop("zips", [])
    params = options.pop("params", [])
    return from_options({"trials": 2, **options}, "safe", [*params, *zips])  # type: ignore


def test_zipped_axes_advance_together_beside_the_grid(tmp_path: Path) -> None:
    out = stress(tmp_path, "zip", "--policies", "lemma,safe", "--param", "gamma=0.5,2",
                 "--zip", "agents=4,6", "steps=30,45")
    doc = json.loads((out / "stress.json").read_text())
    points = doc["sweep"]["points"]
    got = [(p["gamma"], p["agents"], p["steps"]) for p in points]
    assert got == [(0.5, 4, 30), (0.5, 6, 45), (2.0, 4, 30), (2.0, 6, 45)]
    assert doc["sweep"]["axes"] == ["gamma", "agents", "steps"]
    assert doc["sweep"]["zip"] == [["agents", "steps"]]
    # a label names one value per group: steps follows agents, it is not a token of its own
    assert [p["label"] for p in points] == ["gamma=0.5, agents=4", "gamma=0.5, agents=6",
                                           "gamma=2, agents=4", "gamma=2, agents=6"]
    table = rows(out, "trials.csv")
    for i, (gamma, agents, steps) in enumerate(got):
        alone = run_stress(StressConfig(agents, 4, "random:1-5", ("lemma", "safe"), steps, 3,
                                        gamma=gamma))
        mine = [r for r in table if r["point"] == str(i)]
        assert [float(r["energy"]) for r in mine] == [t.energy for t in alone.trials]


def test_a_sweep_file_zip_equals_the_command_line_zip(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('trials = 4\nseed = 3\npolicies = ["safe"]\nT = "0.5/N"\n'
                 '[[zip]]\nagents = [4, 5]\nsteps = ["2tc", 40]\n')
    a = stress(tmp_path, "file", "--sweep", str(f))
    b = stress(tmp_path, "cli", "--policies", "safe", "--T", "0.5/N",
               "--zip", "agents=4,5", "steps=2tc,40")
    assert rows(a, "trials.csv") == rows(b, "trials.csv")
    assert rows(a, "summary.csv") == rows(b, "summary.csv")


def test_T_and_K_relative_to_the_team_resolve_per_point() -> None:
    s = sweep(T="0.5/N", steps="2tc", params=["agents=4,9", "gamma=1,2"])
    for p in s.points:  # type: ignore[attr-defined]
        assert 0.5 / p.agents == p.T
        want = 2 * 1.5 * math.sqrt(p.agents) / p.gamma / p.T
        assert p.steps == math.ceil(round(want, 6)) and p.steps >= want - 1e-6
    assert dict(s.grid.relative) == {"T": "0.5/N", "steps": "2tc"}  # type: ignore[attr-defined]
    assert consensus_time(16, 2.0, 1.0) == 2.0  # spacing sqrt(N) / gamma
    swept = sweep(agents=8, params=["T=0.25/N,0.5/N"])
    assert [p.T for p in swept.points] == [0.25 / 8, 0.5 / 8]  # type: ignore[attr-defined]
    assert swept.grid.labels == ("T=0.25/N", "T=0.5/N")  # type: ignore[attr-defined]


@pytest.mark.parametrize(("text", "want"), [
    ("0.5/N", Relative("T", 0.5)), (" 2e-1 / N ", Relative("T", 0.2)), ("0.5", None),
    ("0/N", None), ("x/N", None), ("0.5/n", None), ("3tc", None)])
def test_parse_relative_T(text: str, want: Relative | None) -> None:
    assert parse_relative("T", text) == want


def test_the_relative_horizon_reaches_consensus_where_a_fixed_one_does_not() -> None:
    fixed = run_stress(sweep(agents=24, T="0.5/N", steps=150).points[0])  # type: ignore
    tied = run_stress(sweep(agents=24, T="0.5/N", steps="3tc").points[0])  # type: ignore
    assert all(t.consensus_step is None for t in fixed.trials)
    assert all(t.consensus_step is not None for t in tied.trials)


def test_single_value_options_equal_their_one_value_axes(tmp_path: Path) -> None:
    a = stress(tmp_path, "opt", "--agents", "5", "--steps", "30", "--policies", "lemma",
               "--T", "0.05", "--gamma", "2", "--alpha", "3", "--epsilon", "0.5",
               "--loss", "0.1", "--crashes", "1", "--down", "5", "--spacing", "1.2")
    b = stress(tmp_path, "par", "--agents", "5", "--steps", "30", "--policies", "lemma",
               *(x for kv in ("T=0.05", "gamma=2", "alpha=3", "epsilon=0.5", "loss=0.1",
                              "crashes=1", "down=5", "spacing=1.2") for x in ("--param", kv)))
    ra = rows(a, "trials.csv")
    assert ra == rows(b, "trials.csv")
    assert {(r["T"], r["gamma"], r["alpha"], r["epsilon"], r["loss"], r["crashes"],
             r["down"], r["spacing"]) for r in ra} == \
        {("0.05", "2.0", "3.0", "0.5", "0.1", "1", "5", "1.2")}
    doc = json.loads((b / "stress.json").read_text())
    assert doc["sweep"]["axes"] == [] and doc["sweep"]["points"][0]["label"] == ""


@pytest.mark.parametrize(("args", "words"), [
    (["--agents", "4", "--gamma", "x"], "--gamma: gamma takes numbers, got 'x'"),
    (["--agents", "4", "--T", "0.5/M"], "T takes numbers or C/N"),
    (["--agents", "4", "--steps", "3t"], "steps takes integers or Ctc"),
    (["--zip", "agents=4,5", "steps=10"], "equal numbers of values, got agents 2, steps 1"),
    (["--zip", "agents=4,5", "policy=safe,lemma"], "policy cannot be zipped"),
    (["--zip", "agents=4,5", "agents=6,7"], "listed twice"),
    (["--param", "agents=4,5", "--zip", "agents=6,7", "steps=9,10"], "--zip agents: given twice"),
    (["--agents", "4", "--zip", "agents=6,7", "steps=9,10"], "also given as --agents"),
    (["--zip", "agents=4,4", "steps=9,10"], "agents: a value is listed twice"),
    (["--param", "agents=4,8", "--T", "0.15"], "point 1 (agents=8): T: the paper requires"),
    (["--param", "agents=4,8", "--T", "1.2/N"], "point 0 (agents=4): T: the paper requires"),
    (["--agents", "4", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "--workers and --scheduler: give one of them"),
])
def test_bad_axes_are_one_line_exit_2(args: list[str], words: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    steps = [] if any("steps" in a for a in args) else ["--steps", "5"]
    code = main([*BASE, *steps, "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("swarm: error:") and err.count("\n") == 1, err
    assert words in err, err
    assert not out.exists()


def test_a_zipped_member_of_the_sweep_file_cannot_be_overridden_alone(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[[zip]]\nagents = [4, 5]\nsteps = [10, 20]\n')
    with pytest.raises(SweepError, match="the sweep file zips it with agents"):
        from_options({"trials": 2, "steps": 30}, None, [], str(f))
    with pytest.raises(SweepError, match="zip\\[0\\]: zipped axes need equal"):
        f.write_text('[[zip]]\nagents = [4, 5]\nsteps = [10]\n')
        from_options({"trials": 2}, None, [], str(f))


def test_the_table_shows_what_varies_and_says_what_is_relative(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    stress(tmp_path, "t", "--policies", "safe", "--T", "0.5/N", "--steps", "2tc",
           "--param", "agents=4,5")
    head, columns, *_ = capsys.readouterr().out.splitlines()
    assert "T 0.5/N" in head and "steps 2tc" in head and "swept: agents" in head
    assert columns.split()[:4] == ["agents", "steps", "T", "policy"]  # K and T vary with N


def test_api_gives_the_commands_rows(tmp_path: Path) -> None:
    """rs.stress_trials with the options of a command line writes the same files and
    returns them as tables (one implementation behind both)."""
    cli = stress(tmp_path, "cli", "--policies", "lemma,alg1", "--T", "0.5/N", "--gamma", "1.5",
                 "--param", "loss=0,0.2", "--zip", "agents=4,5", "steps=2tc,30")
    result = rs.stress_trials(trials=4, seed=3, policies="lemma,alg1", T="0.5/N", gamma=1.5,
                              param={"loss": [0, 0.2]},
                              zipped=[{"agents": [4, 5], "steps": ["2tc", 30]}],
                              out=tmp_path / "api")
    api = tmp_path / "api"
    assert rows(api, "trials.csv") == rows(cli, "trials.csv")
    assert rows(api, "summary.csv") == rows(cli, "summary.csv")
    assert sorted(p.name for p in (api / "reproducers").iterdir()) == \
        sorted(p.name for p in (cli / "reproducers").iterdir())
    docs = [json.loads((d / "stress.json").read_text()) for d in (cli, api)]
    assert docs[0]["sweep"] == docs[1]["sweep"]
    frame = result.to_frame()
    assert len(frame) == len(rows(cli, "trials.csv")) == 4 * 2 * 4
    assert frame.energy.tolist() == [float(r["energy"]) for r in rows(cli, "trials.csv")]
    assert len(result.summary_frame()) == 4 * 2
    again = rs.stress_trials(trials=4, seed=3, policies=("lemma", "alg1"), T="0.5/N",
                             gamma=1.5, param={"loss": [0, 0.2]},
                             zipped=[{"agents": [4, 5], "steps": ["2tc", 30]}])
    assert again.out is None and tidy_rows(again.points) == \
        [r | {"reproducer": None} for r in tidy_rows(result.points)]


def test_api_bad_input_is_the_commands_message(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--gamma: gamma takes numbers, got 'x'"):
        rs.stress_trials(agents=4, trials=2, gamma="x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="--zip: zipped axes need equal"):
        rs.stress_trials(trials=2, zipped=[{"agents": [4, 5], "steps": [10]}])
    with pytest.raises(ValueError, match="not empty"):
        (tmp_path / "full").mkdir()
        (tmp_path / "full" / "x").write_text("")
        rs.stress_trials(agents=4, trials=2, steps=5, out=tmp_path / "full")
    with pytest.raises(ValueError, match="--workers and --scheduler"):
        rs.stress_trials(agents=4, trials=2, workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="emulate: give out"):
        rs.stress_trials(agents=4, trials=2, steps=5, emulate=1)


def test_a_zipped_axis_makes_no_panels_of_the_plot(tmp_path: Path) -> None:
    """steps zipped with agents follows it (its value differs with gamma here, since t_c
    does): the plot against agents has one panel per gamma, none per steps."""
    from rangeswarm.viz.sweepplot import facets, sweep_of

    out = stress(tmp_path, "z", "--policies", "safe", "--T", "0.5/N", "--param", "gamma=1,2",
                 "--zip", "agents=4,5", "steps=2tc,3tc")
    sweep = sweep_of(json.loads((out / "stress.json").read_text()), "t")
    assert len({(r["agents"], r["steps"]) for r in sweep.rows}) == 4  # steps varies at an N
    assert facets(sweep, "agents") == ["gamma"]
    assert main(["plot", str(out), "--format", "png", "--x", "agents",
                 "--metric", "consensus_time_median"]) == 0
    assert (out / "plots" / "consensus_time_median-vs-agents.png").is_file()
