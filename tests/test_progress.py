"""The progress display: its eta is a rate of the work done (never of the start-up before
it), it names what runs now, and the stress bar counts trials, policy by policy."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

from rangeswarm.runs.progress import ProgressBar, Weighted, eta
from rangeswarm.study.stress import (
    StressConfig,
    plan_batches,
    run_batch,
    run_stress,
    trial_cost,
)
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


def test_the_eta_is_the_rate_of_the_cost_done() -> None:
    assert eta(0.0, (0.0, 0.0), 10.0) is None  # nothing done yet
    assert eta(0.25, (0.0, 0.0), 0.0) is None  # no time measured
    assert eta(0.25, (0.0, 0.0), 10.0) == pytest.approx(30.0)
    assert eta(0.5, (4.0, 0.25), 14.0) == pytest.approx(20.0)  # rate since the first call
    assert eta(1.0, (0.0, 0.0), 10.0) == 0.0


def test_weighted_progress_counts_trials_and_weighs_them_by_cost() -> None:
    """A mixed-N grid: 100 cheap trials, then 10 trials 100 times dearer. When the cheap
    ones are done, 91 % of the trials but 9 % of the work is: the eta says so."""
    small = StressConfig(4, 100, "sync", ("fixed",), 100, 0)
    large = StressConfig(64, 10, "sync", ("fixed",), 400, 0)
    assert trial_cost(large) / trial_cost(small) == pytest.approx(4 * 16 ** 1.5)
    calls: list[tuple[int, int, str, float]] = []

    class Recorder(ProgressBar):
        def __call__(self, done: int, total: int, note: str = "",
                     work: float | None = None) -> None:
            assert work is not None
            calls.append((done, total, note, work))

    w = Weighted([100, 10], [1.0, 100.0], Recorder("t", io.StringIO()))
    w.advance(0, 50, "cheap")
    w.advance(0, 100)
    assert calls[-1] == (100, 110, "cheap", pytest.approx(100 / 1100))
    assert eta(calls[-1][3], (0.0, 0.0), 10.0) == pytest.approx(100.0)  # not 1 s
    w.advance(1, 2.5, "dear")  # within a part: a fraction of its trials
    assert calls[-1] == (102, 110, "dear", pytest.approx(350 / 1100))
    w.refresh()  # a heartbeat: the same state again
    assert calls[-1] == calls[-2]
    plain: list[tuple[int, int, str]] = []
    resumed = Weighted([10], [100.0], lambda d, t, n="": plain.append((d, t, n)),
                       done_units=100, done_cost=100.0)
    resumed.advance(0, 10, "dear")  # a plain callable gets (done, total, note)
    assert plain == [(110, 110, "dear")] and resumed.work == 1.0


def test_a_large_point_moves_the_bar_within_its_batch() -> None:
    """One batch of a costly point: progress at every step, work strictly growing."""
    cfg = StressConfig(agents=6, trials=2, schedule="sync", policies=("fixed",), steps=30,
                       seed=0)
    works: list[float] = []

    class Recorder(ProgressBar):
        def __call__(self, done: int, total: int, note: str = "",
                     work: float | None = None) -> None:
            assert work is not None
            works.append(work)

    run_stress(cfg, Recorder("t", io.StringIO()))
    assert len(set(works)) >= 30 and works == sorted(works) and works[-1] == 1.0


def test_off_a_terminal_a_line_every_few_seconds_while_work_goes_on() -> None:
    clock = Clock()
    bar = ProgressBar("stress", io.StringIO(), unit="trials", clock=clock, every=5.0)
    clock.now = 2.0
    bar(1, 10, work=0.01)  # the first tenth: a line
    for t in range(3, 30):  # no tenth passes for 27 s (one long point)
        clock.now = float(t)
        bar(1, 10, work=0.01 + t / 10000)
    clock.now = 30.0
    bar(10, 10)
    lines = lines_of(bar)
    assert len(lines) == 1 + 27 // 5 + 1  # one every 5 s, and the last
    assert lines[-1].startswith("stress [" + "#" * 30 + "] 10/10 trials")
    assert "1/10 trials" in lines[1] and "7.0s elapsed" in lines[1]


def test_a_batch_reports_its_simulation_steps_then_its_audits() -> None:
    """The audits take about as long as the simulation (N = 64: 16 s against 13 s for 30
    trials): the bar moves during both."""
    cfg = StressConfig(agents=5, trials=3, schedule="sync", policies=("fixed",), steps=20,
                       seed=0)
    ticks: list[tuple[int, int]] = []
    run_batch(cfg, "fixed", 0, 3, lambda k, n: ticks.append((k, n)))
    fractions = [k / n for k, n in ticks]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert ticks[-3:] == [(4, 6), (5, 6), (6, 6)]  # one per audited trial
    assert max(k / n for k, n in ticks[:-3]) == 0.5  # the simulation: the first half


def test_dask_tasks_of_a_mixed_grid_cost_about_the_same() -> None:
    from rangeswarm.study.cluster import cluster_batch

    points = [StressConfig(n, 200, "sync", ("fixed", "safe"), 300, 0) for n in (4, 16, 64)]
    sizes = cluster_batch(points, threads=2)
    assert sizes[0] >= sizes[1] >= sizes[2] >= 1  # larger points, fewer trials per task
    tasks = plan_batches(points, sizes)
    costs = [trial_cost(points[b.point]) * (b.stop - b.start) for b in tasks]
    assert max(costs) <= 2.5 * sorted(costs)[len(costs) // 2]  # no task dwarfs the others
    one = [StressConfig(8, 100, "sync", ("fixed", "safe"), 300, 0)]
    assert len(plan_batches(one, cluster_batch(one, threads=2))) == 8  # 4 per thread
