"""swarm stress end to end, bounded in size: the table, the files, the reproducers, and the
--emulate path (with stand-in emulators; the real one is tested where it lives)."""

from __future__ import annotations

import csv
import json
import statistics
import sys
import types
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import Trace, load_run
from rangeswarm.spec.scenario import Scenario, load
from rangeswarm.study.audit import Edge, first_lost_edge
from rangeswarm.study.stress import StressConfig, emulate_trials, run_stress, trial_scenarios

pytestmark = pytest.mark.stress
KINDS = ["sync", "periodic:1-5", "random:1-5", "bursty:2-8", "at:1-4"]
POLICIES = ("fixed", "lemma", "alg1", "safe")


@pytest.mark.parametrize("kind", KINDS)
def test_safety_claims_hold_in_a_stress_run(kind: str) -> None:
    cfg = StressConfig(agents=6, trials=60, schedule=kind, policies=POLICIES, steps=150, seed=5)
    result = run_stress(cfg)
    lost = {p: sum(r.lost_edges for r in result.rows(p)) for p in POLICIES}
    assert lost["safe"] == 0
    if kind == "sync":
        assert lost["lemma"] == lost["alg1"] == 0
    for r in result.trials:
        assert r.bound > 0 and r.fixed_energy > 0
        if r.lost_edges == 0:
            assert r.bound <= r.energy * (1 + 1e-12)
            # every kind here keeps gaps <= 9 < max_gap = 10 to the end (docs/stress.md)
            assert 0 < r.joint_bound <= r.bound * (1 + 1e-12)
    # issue 5: safe spends less than lemma on the stress averages (median per-trial ratio;
    # 0.88 to 0.94 here, docs/stress.md has the 1000-trial figures)
    energy = {p: {r.trial: r.energy for r in result.rows(p)} for p in ("lemma", "safe")}
    assert statistics.median(energy["safe"][t] / energy["lemma"][t] for t in energy["safe"]) < 1


def run_cli(tmp_path: Path, *extra: str, seed: int = 0) -> tuple[int, Path]:
    out = tmp_path / f"out-{seed}"
    code = main(["stress", "--agents", "6", "--trials", "40", "--schedule", "random:1-5",
                 "--steps", "120", "--seed", str(seed), "--quiet", "--out", str(out), *extra])
    return code, out


def test_cli_writes_table_json_csv_and_replayable_reproducers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out = run_cli(tmp_path)
    assert code == 0
    table = capsys.readouterr().out
    for p in POLICIES:
        assert f"\n{p} " in table
    doc = json.loads((out / "stress.json").read_text())
    assert [s["policy"] for s in doc["policies"]] == list(POLICIES)
    assert len(doc["trials"]) == 40 * len(POLICIES)
    with (out / "summary.csv").open() as f:
        assert f.readline().startswith("# rangeswarm ")  # the provenance line
        assert [r["policy"] for r in csv.DictReader(f)] == list(POLICIES)
    lossy = [t for t in doc["trials"] if t["lost_edges"]]
    assert lossy, "fixed ranges lose edges on random schedules: expected reproducers"
    assert all(t["reproducer"] for t in lossy)
    assert not any(t["reproducer"] for t in doc["trials"] if not t["lost_edges"])
    for t in lossy[:5]:
        path = Path(t["reproducer"])
        edge = Edge(t["first_lost_step"], t["first_lost_sender"], t["first_lost_receiver"])
        text = path.read_text()
        assert text.splitlines()[1].startswith(
            f"# first lost edge: step {edge.step}, sender {edge.sender}, "
            f"receiver {edge.receiver}")
        assert load(path).policy == t["policy"]
        run = tmp_path / f"replay-{path.stem}"
        assert main(["simulate", str(path), "--out", str(run), "--quiet"]) == 0
        assert first_lost_edge(load_run(run)) == edge


def test_same_seed_same_results_other_seed_other_scenarios(tmp_path: Path) -> None:
    _, a = run_cli(tmp_path / "a")
    _, b = run_cli(tmp_path / "b")
    ja = json.loads((a / "stress.json").read_text())["policies"]
    jb = json.loads((b / "stress.json").read_text())["policies"]
    assert ja == jb
    cfg = StressConfig(6, 3, "random:1-5", ("safe",), 20, seed=1)
    assert trial_scenarios(cfg) != trial_scenarios(replace(cfg, seed=2))


def test_emulate_without_emulator_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "rangeswarm.channel", None)  # its import: ImportError
    code, _ = run_cli(tmp_path, "--emulate", "1")
    assert code == 2
    assert "channel.emulate" in capsys.readouterr().err


def fake_channel(monkeypatch: pytest.MonkeyPatch, shift: float) -> list[Path]:
    calls: list[Path] = []

    def emulate(scenario: Scenario, out: Path, quiet: bool = True) -> Trace:
        calls.append(out)
        t = simulate(scenario)
        return replace(t, positions=t.positions + shift)

    module: Any = types.ModuleType("rangeswarm.channel")
    module.emulate = emulate
    monkeypatch.setitem(sys.modules, "rangeswarm.channel", module)
    return calls


def test_emulate_agreeing_runs_pass(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    calls = fake_channel(monkeypatch, shift=1e-12)
    code, out = run_cli(tmp_path, "--emulate", "2")
    assert code == 0 and len(calls) == 2 * len(POLICIES)
    assert "8 of 8 runs agree" in capsys.readouterr().out
    records = json.loads((out / "stress.json").read_text())["emulate"]
    assert all(r["ok"] for r in records)


def test_emulate_runs_every_point_of_a_grid(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """--emulate on a grid: the first M trials of every point, each point in its own
    directory, the point in every record; a disagreement names its point."""
    calls = fake_channel(monkeypatch, shift=1e-12)
    code, out = run_cli(tmp_path, "--emulate", "1", "--param", "gamma=0.5,1.0")
    assert code == 0 and len(calls) == 2 * len(POLICIES)
    assert {c.parent.name for c in calls} == {"p0", "p1"}
    records = json.loads((out / "stress.json").read_text())["emulate"]
    assert sorted({r["point"] for r in records}) == [0, 1] and all(r["ok"] for r in records)
    assert "8 of 8 runs agree" in capsys.readouterr().out
    fake_channel(monkeypatch, shift=1e-6)
    code, _ = run_cli(tmp_path / "bad", "--emulate", "1", "--param", "gamma=0.5,1.0")
    assert code == 2 and "on point 0 trial 0" in capsys.readouterr().err


def test_emulate_disagreement_is_an_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    fake_channel(monkeypatch, shift=1e-6)
    code, out = run_cli(tmp_path, "--emulate", "1")
    assert code == 2
    assert "disagrees" in capsys.readouterr().err
    assert "positions" in (out / "stress.json").read_text()


def test_emulate_trials_compares_against_the_kept_traces(tmp_path: Path) -> None:
    cfg = StressConfig(4, 3, "periodic:1-3", ("lemma",), 30, seed=9)
    result = run_stress(cfg, keep=2)
    records = emulate_trials(result, tmp_path, 2, lambda s, out, quiet: simulate(s))
    assert [r["ok"] for r in records] == [True, True]


@pytest.mark.parametrize("args", [["--schedule", "weekly"], ["--policies", "fixed,nonsense"],
                                  ["--policies", ","]])
def test_cli_user_errors_are_one_line_exit_2(
    args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["stress", "--agents", "3", "--trials", "2", "--steps", "5", "--quiet",
                 "--out", str(tmp_path), *args])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("swarm: error:") and err.count("\n") == 1


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_emulate_with_the_real_emulator(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "real"
    code = main(["stress", "--agents", "5", "--trials", "6", "--schedule", "bursty:2-6",
                 "--steps", "40", "--seed", "4", "--quiet", "--out", str(out), "--emulate", "1",
                 "--policies", "lemma,safe"])
    assert code == 0
    assert "2 of 2 runs agree" in capsys.readouterr().out
    records = json.loads((out / "stress.json").read_text())["emulate"]
    assert len(records) == 2 and all(r["ok"] for r in records)
