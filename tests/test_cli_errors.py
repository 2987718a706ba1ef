"""Bad input to the swarm command line: one line on stderr, exit 2, never a traceback (one
test per case that printed a traceback, or wrote something invalid, before)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rangeswarm.cli.main import main
from rangeswarm.spec.scenario import PAPER, load, to_toml

PAPER_TOML = to_toml(PAPER)


def swarm(*args: str, stdout: object = subprocess.PIPE) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=120)


def one_line(result: subprocess.CompletedProcess[str], *words: str) -> None:
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    for w in words:
        assert w in result.stderr, result.stderr


def test_scenario_not_utf8(tmp_path: Path) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(PAPER_TOML.replace('"paper"', '"caf\xe9"').encode("latin-1"))
    one_line(swarm("simulate", str(bad), "--no-record"), "not a UTF-8")


@pytest.mark.parametrize("policy", ["os:system", ":", "rangeswarm.model.policies:PlanInput",
                                    "os.path:join", "a b:c"])
def test_policy_not_a_function_of_a_plan(policy: str, tmp_path: Path) -> None:
    one_line(swarm("simulate", "paper", "--policy", policy, "--no-record", "--quiet",
                   "--out", str(tmp_path / "r")), "range policy")


def test_huge_steps_refused_with_the_size(tmp_path: Path) -> None:
    path = tmp_path / "big.toml"
    path.write_text(PAPER_TOML.replace("steps = 400", "steps = 100000000000"))
    one_line(swarm("simulate", str(path), "--no-record", "--quiet", "--out",
                   str(tmp_path / "r")), "GiB")
    assert not (tmp_path / "r").exists()


def test_out_naming_a_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    one_line(swarm("simulate", "paper", "--out", str(tmp_path / "f"), "--quiet"), "--out")


def test_record_naming_a_directory(tmp_path: Path) -> None:
    one_line(swarm("simulate", "paper", "--record", str(tmp_path), "--quiet", "--out",
                   str(tmp_path / "r")), "--record")


@pytest.mark.parametrize("args", [
    ["stress", "--agents", "3", "--trials", "1", "--seed", "-5"],
    ["scenario", "random", "--agents", "3", "--seed", "-1"],
    ["stress", "--agents", "3", "--trials", "1", "--steps", "5", "--quiet",
     "--schedule", "at:1-99999999999999999999"],
    ["stress", "--agents", "100000", "--trials", "1"],
    ["scenario", "random", "--agents", "100000000"],
    ["scenario", "random", "--agents", "3", "--steps", "100000000000000"],
], ids=["stress-seed", "random-seed", "stress-schedule", "stress-agents", "random-agents",
        "random-steps"])
def test_out_of_range_numbers(args: list[str], tmp_path: Path) -> None:
    one_line(swarm(*args, "--out", str(tmp_path / "o")))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag", [["--T", "0"], ["--T", "nan"], ["--T", "0.5"],
                                  ["--gamma", "-1"], ["--gamma", "inf"]])
def test_scenario_random_validates_before_writing(flag: list[str], tmp_path: Path) -> None:
    out = tmp_path / "s.toml"
    one_line(swarm("scenario", "random", "--agents", "4", *flag, "--out", str(out)))
    assert not out.exists()
    printed = swarm("scenario", "random", "--agents", "4", *flag)
    one_line(printed)
    assert printed.stdout == ""


def test_crash_at_or_after_the_last_step(tmp_path: Path) -> None:
    path = tmp_path / "crash.toml"
    path.write_text(PAPER_TOML.replace("[[agents]]", "[[faults.crash]]\nagent = 1\n"
                                       "step = 400\n\n[[agents]]", 1))
    one_line(swarm("simulate", str(path), "--no-record", "--quiet", "--out",
                   str(tmp_path / "r")), "faults.crash[0].step")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_infinite_energy_gives_valid_json(tmp_path: Path) -> None:
    """An energy that overflows is null in summary.json (JSON has no Infinity)."""
    path = tmp_path / "hot.toml"
    text = PAPER_TOML.replace("steps = 400", "steps = 5").replace("range = 3.5", "range = 1e200")
    path.write_text(text)
    out = tmp_path / "r"
    assert main(["simulate", str(path), "--no-record", "--quiet", "--out", str(out)]) == 0

    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    summary = json.loads((out / "summary.json").read_text(), parse_constant=refuse)
    assert summary["total_energy"] is None and summary["energy_per_agent"][0] is None
    assert summary["energy_per_agent"][1] is not None  # the finite ones stay numbers
    reviewed = swarm("review", str(out), "--json")
    assert reviewed.returncode == 0, reviewed.stderr
    assert json.loads(reviewed.stdout, parse_constant=refuse)["total_energy"] is None


def _corrupt_run(tmp_path: Path, how: str) -> Path:
    run = tmp_path / how
    run.mkdir()
    (run / "scenario.toml").write_text(PAPER_TOML)
    from rangeswarm.engine.steplog import MAGIC

    header = MAGIC + (4).to_bytes(8, "little")
    body = {"header": b"NOTASTEPLOG12345",
            "order": header + _fake_record(7),
            "npz": b""}[how]
    if how == "npz":
        (run / "trace.npz").write_bytes(b"PK\x03\x04 not a zip")
    else:
        (run / "steps.bin").write_bytes(body)
    return run


def _fake_record(k: int) -> bytes:
    import numpy as np

    from rangeswarm.engine.steplog import record_dtype, seal

    rec = np.zeros((), dtype=record_dtype(4))
    rec["k"] = k
    return seal(rec.tobytes())  # a whole record, its checksum right, out of order


@pytest.mark.parametrize("how", ["header", "order", "npz"])
@pytest.mark.parametrize("command", ["review", "figures"])
def test_corrupt_run_directory(how: str, command: str, tmp_path: Path) -> None:
    run = _corrupt_run(tmp_path, how)
    one_line(swarm(command, str(run)), str(run))


def test_broken_pipe(tmp_path: Path) -> None:
    """`swarm review D | head`: the reader is gone before the output is written."""
    out = tmp_path / "r"
    assert main(["simulate", "paper", "--no-record", "--quiet", "--out", str(out)]) == 0
    read, write = os.pipe()
    os.close(read)
    with os.fdopen(write, "w") as closed:
        result = swarm("review", str(out), stdout=closed)
    one_line(result, "broken pipe")


def test_usage_errors_are_one_line() -> None:
    one_line(swarm("simulate"), "scenario")
    one_line(swarm("stress", "--agents", "x", "--trials", "1"), "--agents")
    one_line(swarm("nonsense"))


def test_scenario_show_of_a_builtin_still_works() -> None:
    result = swarm("scenario", "show", "paper")
    assert result.returncode == 0 and load_text(result.stdout) == PAPER


def load_text(text: str) -> object:
    import tomllib

    from rangeswarm.spec.scenario import parse

    return parse(tomllib.loads(text))


def test_load_still_reads_utf8_names(tmp_path: Path) -> None:
    path = tmp_path / "utf8.toml"
    path.write_bytes(PAPER_TOML.replace('"paper"', '"caf\xe9"').encode())
    assert load(path).name == "caf\xe9"


def test_scenario_random_out_a_directory(tmp_path: Path) -> None:
    """Found by the fuzz test (tests/test_cli_fuzz.py)."""
    one_line(swarm("scenario", "random", "--agents", "3", "--out", str(tmp_path)), "--out")


@pytest.mark.parametrize("args", [
    ["simulate", "paper", "--policy", "nope"],
    ["run", "paper", "--clock", "realtime", "--drift", "0.9"],
    ["run", "paper", "--phases", "spread"],  # lockstep has no phases
])
def test_refused_runs_leave_no_directory(args: list[str], tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Neither --out nor the default runs/<name>-... is left behind by a refused run."""
    monkeypatch.chdir(tmp_path)
    assert main([*args, "--out", str(tmp_path / "x")]) == 2
    assert main(args) == 2
    assert not (tmp_path / "x").exists()
    assert not any((tmp_path / "runs").glob("*")) if (tmp_path / "runs").exists() else True


DEEP = "steps = 10\nT = 0.1\nx = " + "[" * 5000 + "]" * 5000 + "\n"


@pytest.mark.parametrize("command", [["scenario", "show"], ["simulate"], ["run"]])
def test_scenario_nested_too_deeply(command: list[str], tmp_path: Path) -> None:
    """A 5000-deep array: before, a RecursionError traceback out of tomllib."""
    deep = tmp_path / "deep.toml"
    deep.write_text(DEEP)
    one_line(swarm(*command, str(deep), *(["--no-record"] if len(command) == 1 else [])),
             str(deep), "nested too deeply")


@pytest.mark.parametrize("command", ["simulate", "run"])
@pytest.mark.parametrize("flags", [["--connect", "not a url"], ["--connect", "http://x:1/"],
                                   ["--record", "/dev/full"],
                                   ["--record", "@missing/x/y.rrd"], ["--out", ""],
                                   ["--record", ""]])
def test_recording_and_output_options_are_checked_first(
        command: str, flags: list[str], tmp_path: Path) -> None:
    """Before: the recorder's traceback (and a 0-step run directory left by `run`), an
    OSError traceback for /dev/full, parent directories created for --record, and
    `--out ''` taken as no --out (a default run directory made)."""
    flags = [f.replace("@missing", str(tmp_path / "missing")) for f in flags]
    out = tmp_path / "out"
    argv = [command, "paper", "--quiet", *(["--out", str(out)] if "--out" not in flags else [])]
    here = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    result = subprocess.run([sys.executable, "-m", "rangeswarm.cli", *argv, *flags],
                            cwd=tmp_path, env=here, capture_output=True, text=True, timeout=120)
    one_line(result, flags[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no run directory, no parents


def test_sweep_file_not_utf8(tmp_path: Path) -> None:
    bad = tmp_path / "sweep.toml"
    bad.write_bytes(b"trials = 1\nagents = 3\nname = \"caf\xe9\"\n")
    one_line(swarm("stress", "--sweep", str(bad), "--out", str(tmp_path / "s"), "--quiet"),
             str(bad), "not a UTF-8")


def _simulated(tmp_path: Path) -> Path:
    out = tmp_path / "r"
    assert main(["simulate", "paper", "--no-record", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("command", ["review", "figures"])
def test_trace_file_with_a_flipped_bit(command: str, tmp_path: Path) -> None:
    """A flipped bit in trace.npz's compressed data: before, a zlib.error traceback."""
    run = _simulated(tmp_path)
    data = bytearray((run / "trace.npz").read_bytes())
    data[200] ^= 0x10  # inside the first member's deflated data
    (run / "trace.npz").write_bytes(bytes(data))
    one_line(swarm(command, str(run)), str(run / "trace.npz"))


def test_figures_out_naming_a_file(tmp_path: Path) -> None:
    run = _simulated(tmp_path)
    (tmp_path / "taken").write_text("mine")
    one_line(swarm("figures", str(run), "--out", str(tmp_path / "taken")), "--out")
    assert (tmp_path / "taken").read_text() == "mine"
    one_line(swarm("figures", str(run), "--out", ""), "--out")


def test_review_without_a_recording_names_the_directory_trace(tmp_path: Path) -> None:
    """summary.json edited: the warning spoke of "the recording" where there is none."""
    run = _simulated(tmp_path)
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(summary | {"total_energy": 1.0}))
    result = swarm("review", str(run))
    assert result.returncode == 0, result.stderr
    assert result.stderr == ("swarm: warning: the run directory's trace and its summary.json "
                             "differ in total_energy; shown: what the run directory's trace "
                             "holds\n")


@pytest.mark.parametrize("send", ["often", "os:system", "rangeswarm.model.sendpolicies:SendInput",
                                  "a b:c"])
def test_send_policy_not_a_function_of_a_send_input(send: str, tmp_path: Path) -> None:
    one_line(swarm("simulate", "paper", "--send", send, "--no-record", "--quiet",
                   "--out", str(tmp_path / "r")), "send policy")



def test_crash_faults_with_a_send_policy_are_no_longer_refused(tmp_path: Path) -> None:
    # issue 24: the scenario was refused with one line, exit 2; the simulator takes it now
    path = tmp_path / "crash.toml"
    path.write_text(PAPER_TOML.replace("steps = 400", "steps = 30") + (
        "\n[faults]\n\n[[faults.crash]]\nagent = 1\nstep = 5\nrestart = 9\n"))
    ok = swarm("simulate", str(path), "--send", "selftriggered", "--no-record", "--quiet",
               "--out", str(tmp_path / "sim"))
    assert ok.returncode == 0, ok.stderr
    assert json.loads((tmp_path / "sim" / "summary.json").read_text())["down_agent_steps"] == 4
