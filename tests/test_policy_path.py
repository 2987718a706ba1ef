"""Dotted-path policies resolve against the current directory (no PYTHONPATH), in the
launcher and in its isolated children; review and figures never import them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from rangeswarm.model.policies import POLICY_ROOT_ENV, PolicyError, resolve

POLICY = """\
from pathlib import Path

from rangeswarm.model.policies import lemma

with Path(__file__).with_name("imported.txt").open("a") as marker:
    marker.write("x")


def wide(plan):
    return lemma(plan) * 1.25
"""


def clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", POLICY_ROOT_ENV)}
    return env


@pytest.fixture
def project(tmp_path: Path) -> Iterator[Path]:
    """A researcher's directory with their own policy module in it."""
    home = tmp_path / "study"
    home.mkdir()
    module = f"wide_{os.getpid()}_{abs(hash(str(tmp_path))) % 10**8}"
    (home / f"{module}.py").write_text(POLICY)
    (home / "name.txt").write_text(module)
    yield home
    sys.modules.pop(module, None)
    if str(home) in sys.path:
        sys.path.remove(str(home))


def test_resolves_against_the_current_directory(project: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    module = (project / "name.txt").read_text()
    monkeypatch.delenv("PYTHONPATH", raising=False)
    monkeypatch.delenv(POLICY_ROOT_ENV, raising=False)
    monkeypatch.chdir(project)
    assert resolve(f"{module}:wide").array.__name__ == "wide"
    with pytest.raises(PolicyError, match=r"has no function 'narrow'"):
        resolve(f"{module}:narrow")
    with pytest.raises(PolicyError, match=r"cannot import 'absent_mod_xyz' \(looked in "):
        resolve("absent_mod_xyz:f")


def test_an_isolated_child_resolves_against_the_given_root(project: Path,
                                                           tmp_path: Path) -> None:
    """``python -I`` has neither the current directory nor PYTHONPATH on its path: the
    launcher's RANGESWARM_POLICY_ROOT is what finds the module."""
    module = (project / "name.txt").read_text()
    code = ("from rangeswarm.model.policies import resolve; "
            f"print(resolve('{module}:wide').array.__name__)")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    ok = subprocess.run([sys.executable, "-I", "-c", code], cwd=elsewhere, text=True,
                        capture_output=True, env=clean_env() | {POLICY_ROOT_ENV: str(project)},
                        timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.strip() == "wide"
    missing = subprocess.run([sys.executable, "-I", "-c", code], cwd=elsewhere, text=True,
                             capture_output=True, env=clean_env(), timeout=60)
    assert missing.returncode != 0 and "cannot import" in missing.stderr


def swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args], cwd=cwd, text=True,
                          capture_output=True, env=clean_env(), timeout=240)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_swarm_run_with_a_local_policy_then_review_without_it(project: Path,
                                                               tmp_path: Path) -> None:
    """``swarm run`` in the study directory finds ./<module>.py in the launcher and in every
    agent process (no PYTHONPATH) and equals ``swarm simulate``; a colleague without the
    module reviews the recording and draws the figures (the policy is never imported)."""
    module = (project / "name.txt").read_text()
    policy = f"{module}:wide"
    (project / "short.toml").write_text(_short_paper(policy))
    sim = swarm("simulate", "short.toml", "--out", "sim", "--quiet", cwd=project)
    assert sim.returncode == 0, sim.stderr
    emu = swarm("run", "short.toml", "--out", "emu", "--quiet", "--no-record", cwd=project)
    assert emu.returncode == 0, emu.stderr
    # the launcher imported it once, each of the 4 agent processes once, simulate once
    assert (project / "imported.txt").read_text() == "x" * 6
    from rangeswarm.runs.compare import compare_traces
    from rangeswarm.runs.trace import load_run

    assert compare_traces(load_run(project / "sim"), load_run(project / "emu")) == []
    sim_summary = json.loads((project / "sim" / "summary.json").read_text())
    assert sim_summary["policy"] == policy

    colleague = tmp_path / "colleague"
    colleague.mkdir()
    for run in ("sim", "emu"):
        (project / run).rename(colleague / run)
    (project / "imported.txt").unlink()
    for args in (["review", "sim"], ["review", "--json", "emu"], ["figures", "sim"],
                 ["figures", "emu"]):
        done = swarm(*args, cwd=colleague)
        assert done.returncode == 0, done.stderr
    assert not (project / "imported.txt").exists()
    reviewed = json.loads(swarm("review", "--json", "sim", cwd=colleague).stdout)
    assert reviewed["total_energy"] == sim_summary["total_energy"]


def _short_paper(policy: str) -> str:
    from dataclasses import replace

    from rangeswarm.spec.scenario import PAPER, to_toml

    return to_toml(replace(PAPER, steps=30, policy=policy))


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_a_policy_that_cannot_be_imported_is_one_line(tmp_path: Path, command: str) -> None:
    """The scenario loads (no import); the run refuses it before any process starts."""
    (tmp_path / "s.toml").write_text(_short_paper("nowhere_to_be_found:wide"))
    done = swarm(command, "s.toml", "--out", "run", "--quiet", "--no-record", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert "range policy 'nowhere_to_be_found:wide': cannot import" in done.stderr
    assert not (tmp_path / "run").exists()
