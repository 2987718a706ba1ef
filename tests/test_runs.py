"""Runs never clobber each other: exclusive run directories, --out refused unless --force
(which replaces the directory whole), sanitised names, `swarm review DIR` checks that the
recording is the directory's own; a recorder that dies does not abort the run."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from emu_helpers import assert_traces_equal

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs import rundir
from rangeswarm.runs.rundir import default_run_dir, safe_name
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, to_toml
from rangeswarm.study.generate import random_scenario


def swarm(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=150)


def test_default_run_dirs_are_exclusive(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(rundir.time, "strftime", lambda *a: "20260101-000000")
    made = [default_run_dir("paper", "emu") for _ in range(3)]
    assert len(set(made)) == 3 and all(p.is_dir() and not any(p.iterdir()) for p in made)
    assert [p.name for p in made] == ["paper-emu-20260101-000000", "paper-emu-20260101-000000-2",
                                      "paper-emu-20260101-000000-3"]


@pytest.mark.integration
def test_two_runs_started_in_the_same_second(tmp_path: Path) -> None:
    """Two `swarm run paper` at once, from one directory: two run directories, each with
    its own run's trace."""
    procs = [subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", "paper",
                               "--quiet", "--no-record"], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outputs = [p.communicate(timeout=150) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err
    dirs = sorted((tmp_path / "runs").iterdir())
    assert len(dirs) == 2, dirs
    runs = {json.loads((d / "summary.json").read_text())["run"] for d in dirs}
    assert len(runs) == 2
    for d in dirs:
        assert_traces_equal(load_run(d), simulate(PAPER))
        logs = sorted(p.name for p in (d / "logs").iterdir())
        assert logs == [f"agent-{i}.log" for i in range(4)]


def test_out_refused_when_not_empty_and_replaced_whole_with_force(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "paper", "--out", str(out), "--quiet"]) == 0
    (out / "logs").mkdir()
    (out / "logs" / "agent-7.log").write_text("an older run\n")
    before = (out / "summary.json").read_text()
    refused = swarm("simulate", "paper", "--policy", "lemma", "--out", str(out), "--quiet",
                    "--no-record")
    assert refused.returncode == 2 and "--force" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    assert (out / "summary.json").read_text() == before and (out / "session.rrd").exists()
    forced = swarm("simulate", "paper", "--policy", "lemma", "--out", str(out), "--quiet",
                   "--no-record", "--force")
    assert forced.returncode == 0, forced.stderr
    assert sorted(p.name for p in out.iterdir()) == ["scenario.toml", "summary.json",
                                                     "trace.npz"]
    assert json.loads((out / "summary.json").read_text())["policy"] == "lemma"


def test_force_replaces_only_run_directories(tmp_path: Path) -> None:
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    result = swarm("simulate", "paper", "--out", str(other), "--force", "--quiet")
    assert result.returncode == 2 and (other / "thesis.tex").read_text() == "precious"
    (tmp_path / "scenario.toml").write_text(to_toml(PAPER))  # the cwd looks like a run dir
    result = swarm("simulate", "paper", "--out", ".", "--force", "--quiet", cwd=tmp_path)
    assert result.returncode == 2 and (tmp_path / "notes" / "thesis.tex").exists()


@pytest.mark.parametrize("name", ["../../x", "/etc/x", "..", "a/../../b", "", "é\\x"])
def test_scenario_name_stays_inside_runs(name: str, tmp_path: Path) -> None:
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    path = work / "s.toml"
    path.write_text(to_toml(PAPER).replace('name = "paper"', f"name = {json.dumps(name)}")
                    .replace("steps = 400", "steps = 3"))
    result = swarm("simulate", str(path), "--quiet", "--no-record", cwd=work)
    assert result.returncode == 0, result.stderr
    (made,) = (work / "runs").iterdir()
    assert made.parent == work / "runs" and (made / "trace.npz").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["b"]
    assert "/" not in safe_name(name) and not safe_name(name).startswith(".")


def test_review_refuses_a_recording_of_another_run(tmp_path: Path) -> None:
    """A session.rrd copied from another run (its run id differs, or its steps do): review
    says so and reports the directory's own trace."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", "paper", "--out", str(a), "--quiet"]) == 0
    assert main(["simulate", "paper", "--policy", "fixed", "--out", str(b), "--quiet"]) == 0
    shutil.copy(a / "session.rrd", b / "session.rrd")
    result = swarm("review", str(b), "--json")
    assert result.returncode == 0, result.stderr
    assert "disagrees" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert json.loads(result.stdout)["policy"] == "fixed"

    c = tmp_path / "c"  # the same arrays, but another run's recording
    assert main(["simulate", "paper", "--out", str(c), "--quiet", "--no-record"]) == 0
    shutil.copy(a / "session.rrd", c / "session.rrd")
    assert "warning" not in swarm("review", str(c)).stderr  # no run id: the arrays agree
    summary = json.loads((c / "summary.json").read_text()) | {"run": "c"}
    (c / "summary.json").write_text(json.dumps(summary))
    result = swarm("review", str(c))
    assert result.returncode == 0 and "of run a" in result.stderr, result.stderr
    assert "run directory" in result.stdout


def _observer(launcher: subprocess.Popen[bytes]) -> psutil.Process | None:
    for child in psutil.Process(launcher.pid).children(recursive=True):
        try:
            if "rangeswarm.viz" in child.cmdline():
                return child
        except psutil.Error:
            pass
    return None


@pytest.mark.integration
@pytest.mark.timeout(240)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_dead_recorder_does_not_abort_the_run(sig: signal.Signals, tmp_path: Path) -> None:
    """The recorder stopped mid-run: the run goes on to the end (exit 0, every step in
    trace.npz), the launcher says the recording is incomplete, summary.json says what it
    lacks, and `swarm review DIR` reports the directory's whole trace."""
    from rangeswarm.engine.steplog import steps_on_disk

    scenario = random_scenario(4, seed=5, steps=3000)
    path, out = tmp_path / "s.toml", tmp_path / "run"
    path.write_text(to_toml(scenario))
    launcher = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", str(path),
                                 "--out", str(out), "--quiet"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while steps_on_disk(out) <= 30:
            assert time.monotonic() < deadline and launcher.poll() is None
            time.sleep(0.01)
        observer = _observer(launcher)
        assert observer is not None
        observer.send_signal(sig)
        _, stderr = launcher.communicate(timeout=180)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr
    assert "recording is incomplete" in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == scenario.steps and summary["reason"] == "completed"
    recording = summary["recording"]
    assert recording["complete"] is False and "steps" in recording["lacks"]
    assert recording["recorder_exit"] == -sig or recording["recorder_exit"] == 0
    assert_traces_equal(load_run(out), simulate(scenario))
    reviewed = swarm("review", str(out), "--json")
    assert reviewed.returncode == 0, reviewed.stderr
    assert json.loads(reviewed.stdout)["steps"] == scenario.steps
    assert "reviewing the directory's trace" in reviewed.stderr


@pytest.mark.integration
def test_complete_recording_is_said_complete(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = swarm("run", "paper", "--out", str(out), "--quiet")
    assert result.returncode == 0 and "incomplete" not in result.stderr, result.stderr
    assert json.loads((out / "summary.json").read_text())["recording"] == {
        "complete": True, "recorder_exit": 0, "recorded_steps": PAPER.steps}
    assert "warning" not in swarm("review", str(out)).stderr


DRIVER = """
import sys
import rangeswarm.channel.emulator as emulator
import rangeswarm.cli.main as cli
fake, out = sys.argv[1], sys.argv[2]
emulator.emulate.__kwdefaults__["observer_cmd"] = (sys.executable, fake)
cli.observer_args = lambda args, run_dir: ["--out", out, "--linger", "60"]
raise SystemExit(cli.main(sys.argv[3:]))
"""


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_interrupted_after_the_last_step_is_not_partial(tmp_path: Path) -> None:
    """SIGINT while the launcher waits for its (lingering) observer after the last step:
    the run is complete and says so (exit 0, summary reason completed, never 'partial')."""
    fake = Path(__file__).parent / "fake_viz.py"
    got, out = tmp_path / "got.npz", tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(fake), str(got), "run", "paper", "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not got.exists():  # the observer has the EndRecord: the run is over
            assert time.monotonic() < deadline and launcher.poll() is None, \
                launcher.communicate()
            time.sleep(0.02)
        launcher.send_signal(signal.SIGINT)
        stdout, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr
    assert "partial" not in stdout and "after the last step" in stderr, (stdout, stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == PAPER.steps and summary["reason"] == "completed"
    assert_traces_equal(load_run(out), simulate(PAPER))


def _seconds(code: str) -> float:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.monotonic() - t0


def _before_the_project(stderr: str) -> bool:
    """Whether stderr is the traceback of a SIGINT that came while the interpreter itself
    was starting (only its frozen runpy and importlib frames), before any code of the
    project ran: out of the project's reach."""
    frames = [line for line in stderr.splitlines() if line.lstrip().startswith('File "')]
    return "Traceback" in stderr and bool(frames) and \
        all(line.lstrip().startswith('File "<frozen ') for line in frames)


@pytest.mark.integration
@pytest.mark.timeout(400)
def test_ctrl_c_during_start_up_is_one_line(tmp_path: Path) -> None:
    """SIGINT at moments spread over the start-up (while the modules load, while the
    processes start): one line on stderr, never a traceback. The interpreter's own first
    moments (before any of the project's code runs) are out of reach: a moment that fell
    there (a busy machine starts an interpreter slower than measured) is sampled again,
    later."""
    bare = min(_seconds("pass") for _ in range(3))  # the interpreter and its site module
    load = max(min(_seconds("import rangeswarm.cli") for _ in range(2)), bare + 0.1)
    delays = [bare + 0.05 + (load - bare) * f for f in (0.2, 0.5, 0.8)] + \
        [load + d for d in (0.1, 0.4, 0.8)]
    for n, delay in enumerate(delays):
        for attempt in range(10):
            launcher = subprocess.Popen(
                [sys.executable, "-m", "rangeswarm.cli", "run", "paper", "--out",
                 str(tmp_path / f"run{n}-{attempt}"), "--quiet"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(delay)
            launcher.send_signal(signal.SIGINT)
            _, stderr = launcher.communicate(timeout=60)
            if not _before_the_project(stderr):
                break
            delay += 0.05  # this interpreter started slower than measured (a busy machine)
        assert "Traceback" not in stderr, (delay, stderr)
        if launcher.returncode != 0:  # else it was done before the signal
            assert len(stderr.strip().splitlines()) == 1, (delay, stderr)
            assert "interrupted" in stderr, (delay, stderr)


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_dead_recorder_does_not_abort_a_realtime_run(tmp_path: Path) -> None:
    """The same under the real-time clock: the run goes to its last step without it."""
    out = tmp_path / "run"
    launcher = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", "paper",
                                 "--clock", "realtime", "--speed", "10", "--out", str(out),
                                 "--quiet"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "steps.bin").is_file() or (out / "steps.bin").stat().st_size < 4000:
            assert time.monotonic() < deadline and launcher.poll() is None, \
                launcher.communicate()
            time.sleep(0.01)
        observer = _observer(launcher)
        assert observer is not None
        observer.kill()
        _, stderr = launcher.communicate(timeout=180)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr
    assert "recording is incomplete" in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == PAPER.steps and summary["reason"] == "completed"
    assert summary["recording"]["complete"] is False
    assert summary["recording"]["recorder_exit"] == -signal.SIGKILL
