"""Another local user cannot swap what a run's children read.

A run directory (``--out``, or the default root ``runs/``) that another user owns or may
write to is refused in one line before anything runs; the directories a run makes are
0700; and a child refuses a scenario file whose bytes are not the ones the launcher wrote
(the digest in its environment), in one line, exit 2.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from rangeswarm.cli.main import main
from rangeswarm.spec.pin import digest_env
from rangeswarm.spec.scenario import PAPER, to_toml

OTHER_UID = 54321  # no such user here: "another user" to the check


def refused(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(list(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a directory to another user needs root")
def test_out_of_another_user_is_refused(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "theirs"
    out.mkdir(mode=0o777)
    out.chmod(0o777)  # empty, world-writable, made by another user: the trap
    os.chown(out, OTHER_UID, OTHER_UID)
    err = refused(capsys, "run", "paper", "--out", str(out), "--quiet")
    assert "owned by another user" in err
    assert list(out.iterdir()) == []  # nothing written, no child started


def test_world_writable_out_and_run_root_are_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "open"
    out.mkdir()
    out.chmod(0o777)
    assert "writable by other users" in refused(capsys, "run", "paper", "--out", str(out),
                                                "--quiet")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs").chmod(0o777)
    assert "run root runs: writable by other users" in refused(capsys, "run", "paper",
                                                               "--quiet")
    assert list((tmp_path / "runs").iterdir()) == []


def test_run_directories_are_private(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "paper", "--out", "a/b", "--no-record", "--quiet"]) == 0
    assert main(["simulate", "paper", "--no-record", "--quiet"]) == 0
    (made,) = (tmp_path / "runs").iterdir()
    for d in (tmp_path / "a" / "b", tmp_path / "runs", made):
        assert stat.S_IMODE(d.stat().st_mode) == 0o700, d


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_child_refuses_a_swapped_scenario(clock: str, tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(replace(PAPER, steps=10).with_policy("fixed")))  # the swap
    env = os.environ | digest_env(to_toml(PAPER))  # what the launcher wrote and pinned
    done = subprocess.run([sys.executable, "-m", "rangeswarm.agents", "--clock", clock,
                           "--connect", "tcp/127.0.0.1:9", "--run", "r", "--id", "0",
                           "--scenario", str(path)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "not the scenario the launcher wrote" in \
        done.stderr, done.stderr


def test_the_scenario_the_children_read_is_this_users_only(tmp_path: Path) -> None:
    """The emulator's step log writes scenario.toml, which every child reads: mode 0600."""
    from rangeswarm.engine.steplog import StepLog

    log = StepLog(tmp_path, PAPER)
    log.close()
    assert stat.S_IMODE((tmp_path / "scenario.toml").stat().st_mode) == 0o600
