"""The progress display: its eta is a rate of the work done (never of the start-up before
it), it names what runs now, and the stress bar counts trials, policy by policy."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

from rangeswarm.runs.progress import ProgressBar
from rangeswarm.study.stress import StressConfig, run_stress
from rangeswarm.study.table import format_table


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def lines_of(bar: ProgressBar) -> list[str]:
    stream = bar.stream
    assert isinstance(stream, io.StringIO)
    return stream.getvalue().splitlines()


def test_eta_leaves_out_the_start_up_before_the_first_step() -> None:
    clock = Clock()
    bar = ProgressBar("emulate", io.StringIO(), clock=clock)
    clock.now = 100.0  # 100 s of start-up (processes, ready tokens) before step 1
    bar(1, 1000)
    clock.now = 101.0
    bar(101, 1000)  # 100 steps a second since then
    clock.now = 110.0
    bar(1000, 1000)
    first, second, last = lines_of(bar)
    assert first.endswith("1/1000  100.0s elapsed, eta   --")  # no rate measured yet
    assert second.endswith("101/1000  101.0s elapsed, eta   9.0s")  # 899 steps at 100/s
    assert last.endswith("1000/1000  110.0s elapsed, eta   0.0s")


def test_the_bar_names_its_unit_and_what_runs_now() -> None:
    clock = Clock()
    bar = ProgressBar("stress", io.StringIO(), unit="trials", clock=clock)
    clock.now = 2.0
    bar(5, 10, "policy alg1")
    assert lines_of(bar) == [
        "stress [###############...............] 5/10 trials  policy alg1    2.0s elapsed, "
        "eta   --"]


def test_stress_progress_counts_trials_policy_by_policy() -> None:
    cfg = StressConfig(agents=4, trials=3, schedule="sync", policies=("fixed", "alg1"),
                       steps=20, seed=0)
    calls: list[tuple[int, int, str]] = []
    run_stress(cfg, lambda done, total, note="": calls.append((done, total, note)))
    assert {total for _, total, _ in calls} == {6}  # 3 trials x 2 policies
    assert [d for d, _, _ in calls] == sorted(d for d, _, _ in calls)  # never backwards
    assert calls[-1] == (6, 6, "policy alg1")
    assert {note for d, _, note in calls if d < 3} == {"policy fixed"}
    assert max(d for d, _, note in calls if note == "policy fixed") == 3


def test_a_long_policy_name_keeps_the_stress_table_in_columns(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "a_module_with_a_rather_long_name.py").write_text(
        "def keep_the_initial_range(plan):\n    return plan.initial_range.copy()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    name = "a_module_with_a_rather_long_name:keep_the_initial_range"
    cfg = StressConfig(agents=4, trials=2, schedule="sync", policies=("alg1", name),
                       steps=20, seed=0)
    header, *rows = format_table(run_stress(cfg)).splitlines()[1:4]
    assert rows[1].startswith(name + " ")
    ends = [m.end() for m in re.finditer(r"\S+", header) if m.group() != "energy"][1:]
    for row in rows:  # each number ends where its column's title does
        assert len(row) == len(header)
        assert [m.end() for m in re.finditer(r"\S+", row)][1:] == ends
