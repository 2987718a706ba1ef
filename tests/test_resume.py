"""An interrupted `swarm stress` keeps its finished trials (DIR/journal.jsonl) and
`--resume DIR` completes it to the files of an uninterrupted run, byte for byte; resume
refuses another run or other code in one line (exit 2)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from machine import generous

import rangeswarm.study.journal
from rangeswarm.cli.main import main
from rangeswarm.study.journal import NAME, Journal
from rangeswarm.study.stress import StressConfig, plan_batches

pytestmark = pytest.mark.stress
ROOT = Path(__file__).resolve().parent.parent
BASE = ["stress", "--agents", "5", "--steps", "120", "--seed", "3", "--policies",
        "fixed,safe", "--quiet"]
RUN = [*BASE, "--trials", "16", "--param", "gamma=0.5,2"]
TOTAL = 2 * 2 * 16  # points x policies x trials


def files(out: Path) -> dict[str, bytes]:
    """The result files of a run directory whose rows must not depend on interruptions."""
    names = ["trials.csv", "summary.csv", *(f"reproducers/{p.name}" for p in
                                           sorted((out / "reproducers").glob("*.toml")))]
    return {n: (out / n).read_bytes() for n in names}


def results_of(doc_path: Path) -> dict[str, object]:
    doc = json.loads(doc_path.read_text())
    return {k: doc[k] for k in ("sweep", "policies", "trials", "config")}


@pytest.fixture
def uninterrupted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The reference: RUN without interruption, into the relative directory ``run``."""
    where = tmp_path / "whole"
    where.mkdir()
    monkeypatch.chdir(where)
    assert main([*RUN, "--out", "run", "--batch", "3"]) == 0
    return where / "run"


def trial_lines(out: Path) -> int:
    try:
        lines = (out / NAME).read_bytes().splitlines()
    except FileNotFoundError:
        return 0
    return sum(line.startswith(b'{"point"') for line in lines)


def interrupt_after(monkeypatch: pytest.MonkeyPatch, batches: int) -> None:
    """A test hook: Ctrl-C right after the journal took ``batches`` batches."""
    original = Journal.__call__
    seen = [0]

    def call(self: Journal, batch: object, rows: list) -> None:  # type: ignore[type-arg]
        original(self, batch, rows)  # type: ignore[arg-type]
        seen[0] += 1
        if seen[0] == batches:
            raise KeyboardInterrupt

    monkeypatch.setattr(Journal, "__call__", call)


def test_sigint_of_a_real_run_then_resume_gives_the_uninterrupted_files(
        uninterrupted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    where = tmp_path / "cut"
    where.mkdir()
    out = where / "run"
    env = os.environ | {"PYTHONPATH": str(ROOT)}  # this checkout's code
    child = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", *RUN, "--out", "run",
                              "--batch", "1"], cwd=where, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + generous(60.0)
        while trial_lines(out) < 2 and child.poll() is None:
            assert time.monotonic() < deadline, "no trial finished"
            time.sleep(0.01)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=generous(60.0))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, err
    kept = trial_lines(out)
    assert 2 <= kept < TOTAL, kept  # some trials kept, not all: a real interruption
    assert f"{kept} of {TOTAL} trial runs are kept" in err and "--resume run" in err, err
    assert not (out / "trials.csv").exists()
    monkeypatch.chdir(where)
    assert main(["stress", "--resume", "run", "--quiet"]) == 0
    assert files(out) == files(uninterrupted)
    assert results_of(out / "stress.json") == results_of(uninterrupted / "stress.json")
    run = json.loads((out / "stress.json").read_text())["run"]
    assert [s["trials"] for s in run["sessions"]] == [kept, TOTAL - kept]
    assert "run" in capsys.readouterr().out


def test_resume_with_the_same_arguments_and_of_a_finished_run(
        uninterrupted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    where = tmp_path / "hook"
    where.mkdir()
    monkeypatch.chdir(where)
    interrupt_after(monkeypatch, 3)
    assert main([*RUN, "--out", "run", "--batch", "2"]) == 130
    monkeypatch.undo()
    monkeypatch.chdir(where)
    assert trial_lines(where / "run") == 6
    assert main([*RUN, "--resume", "run", "--batch", "5"]) == 0  # any batch size
    assert files(where / "run") == files(uninterrupted)
    before = files(where / "run")
    assert main(["stress", "--resume", "run", "--quiet"]) == 0  # nothing left to run
    assert files(where / "run") == before
    assert trial_lines(where / "run") == TOTAL


def test_a_torn_last_line_is_left_out_and_a_damaged_line_refused(
        uninterrupted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    where = tmp_path / "torn"
    where.mkdir()
    monkeypatch.chdir(where)
    interrupt_after(monkeypatch, 2)
    assert main([*RUN, "--out", "run", "--batch", "4"]) == 130
    monkeypatch.undo()
    monkeypatch.chdir(where)
    journal = where / "run" / NAME
    whole = journal.read_bytes()
    lines = whole.splitlines(keepends=True)
    journal.write_bytes(whole[:-len(lines[-1]) // 2])  # killed while writing the last line
    assert main(["stress", "--resume", "run", "--quiet"]) == 0
    assert files(where / "run") == files(uninterrupted)
    capsys.readouterr()
    lines = journal.read_bytes().splitlines(keepends=True)
    journal.write_bytes(b"".join([*lines[:3], b'{"point": 0, "tri\n', *lines[4:]]))
    assert main(["stress", "--resume", "run", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"swarm: error: --resume run: {NAME} line 4 is damaged\n"


@pytest.mark.parametrize(("args", "message"), [
    (["--trials", "17", "--param", "gamma=0.5,2"],
     "point 0: trials is 16 in the recorded run, 17 here"),
    (["--trials", "16", "--param", "gamma=0.5,3"],
     "point 1: gamma is 2.0 in the recorded run, 3.0 here"),
    (["--trials", "16", "--param", "gamma=0.5"],
     "the recorded run has 2 point(s), these arguments make 1"),
    (["--trials", "16", "--param", "spacing=1.5,2"], "the recorded run sweeps gamma, these "
     "arguments spacing"),
    (["--out", "x"], "--resume DIR writes into DIR: give no --out or --force with it"),
])
def test_resume_refuses_another_run_in_one_line(
        args: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    interrupt_after(monkeypatch, 1)
    assert main([*RUN, "--out", "run"]) == 130
    capsys.readouterr()
    assert main([*BASE, "--resume", "run", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_resume_refuses_other_code_and_directories_without_a_journal(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    interrupt_after(monkeypatch, 1)
    assert main([*RUN, "--out", "run"]) == 130
    capsys.readouterr()
    monkeypatch.setattr(rangeswarm.study.journal, "code_digest", lambda: "0" * 64)
    assert main(["stress", "--resume", "run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "resume with the code that started it" in err, err
    monkeypatch.setattr(rangeswarm.study.journal, "version", lambda: "9.9.9")
    assert main(["stress", "--resume", "run"]) == 2
    assert "this is 9.9.9" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["stress", "--resume", "empty"]) == 2
    err = capsys.readouterr().err
    assert err == f"swarm: error: --resume empty: no {NAME} (not a stress run directory)\n"


def test_an_interrupted_directory_is_replaced_only_with_force(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    interrupt_after(monkeypatch, 1)
    assert main([*RUN, "--out", "run"]) == 130
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    assert main([*RUN, "--out", "run"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main([*RUN, "--out", "run", "--force"]) == 0
    assert trial_lines(tmp_path / "run") == TOTAL


@settings(max_examples=60, deadline=None)
@given(trials=st.lists(st.integers(1, 9), min_size=1, max_size=3),
       size=st.integers(1, 5), data=st.data())
def test_batches_cover_exactly_the_trials_not_done(trials: list[int], size: int,
                                                  data: st.DataObject) -> None:
    points = [StressConfig(4, b, "sync", ("fixed", "safe"), 10, 0) for b in trials]
    every = [(p, pol, t) for p, b in enumerate(trials) for pol in ("fixed", "safe")
             for t in range(b)]
    done = set(data.draw(st.lists(st.sampled_from(every), unique=True)))
    batches = plan_batches(points, size, done)
    planned = [(b.point, b.policy, t) for b in batches for t in range(b.start, b.stop)]
    assert planned == [k for k in every if k not in done]  # each once, in row order
    assert all(1 <= b.stop - b.start <= size for b in batches)
    if not done:  # as before resuming existed: runs of `size` from trial 0
        assert [(b.start, b.stop) for b in batches[:1]] == [(0, min(size, trials[0]))]
