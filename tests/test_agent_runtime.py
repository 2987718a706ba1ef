"""Zenoh's runtime configuration per role: agent processes run Zenoh on one worker thread
by default (rangeswarm/net/runtime.py), settable, checked; the channel keeps Zenoh's defaults."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from rangeswarm.channel import emulate
from rangeswarm.net import runtime as runtime
from rangeswarm.study.generate import random_scenario


@pytest.mark.parametrize("value", [runtime.ONE_WORKER, "", "(app: (worker_threads: 2))",
                                   " ( rx : ( handover : app , ) , ) "])
def test_check_accepts_runtime_values(value: str) -> None:
    assert runtime.check(value) == value


@pytest.mark.parametrize("value", ["(bogus: (worker_threads: 1))", "(app: (bogus: 1))",
                                   "(app: (handover: bogus))", "(app: (worker_threads: 0))",
                                   "app: (worker_threads: 1)", "(app: (worker_threads: 1)"])
def test_check_rejects_what_zenoh_would_panic_on(value: str) -> None:
    with pytest.raises(ValueError, match="zenoh runtime"):
        runtime.check(value)


def test_apply_precedence_option_env_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 7))")  # inherited: ignored
    monkeypatch.delenv(runtime.AGENT_ENV, raising=False)
    assert runtime.apply() == runtime.ONE_WORKER == os.environ["ZENOH_RUNTIME"]
    monkeypatch.setenv(runtime.AGENT_ENV, "(app: (worker_threads: 2))")
    assert runtime.apply() == "(app: (worker_threads: 2))" == os.environ["ZENOH_RUNTIME"]
    assert runtime.apply("") == "" and "ZENOH_RUNTIME" not in os.environ


def test_several_subscribers_keep_zenoh_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    """A packed process with several delivery subscribers hung with one worker (test_scale:
    ids 0 2 4, or --no-bundle): Zenoh's defaults there unless asked explicitly."""
    monkeypatch.delenv(runtime.AGENT_ENV, raising=False)
    assert runtime.apply(subscribers=3) == "" and "ZENOH_RUNTIME" not in os.environ
    assert runtime.apply(subscribers=1) == runtime.ONE_WORKER
    assert runtime.apply(runtime.ONE_WORKER, subscribers=3) == runtime.ONE_WORKER


def test_recorder_runtime_ignores_the_agents_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    """The recorder (env=None): one worker unless its own option says otherwise."""
    monkeypatch.setenv(runtime.AGENT_ENV, "(app: (worker_threads: 2))")
    assert runtime.apply(env=None) == runtime.ONE_WORKER == os.environ["ZENOH_RUNTIME"]
    assert runtime.apply("", env=None) == "" and "ZENOH_RUNTIME" not in os.environ


def test_bad_recorder_runtime_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "rangeswarm.viz", "--connect",
                          "tcp/127.0.0.1:1", "--run", "r", "--record", str(tmp_path / "x.rrd"),
                          "--zenoh-runtime", "(app: (bogus: 1))"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and out.stderr.startswith("viz: zenoh runtime")


def test_bad_runtime_is_one_line_and_exit_2(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text("")
    out = subprocess.run([sys.executable, "-m", "rangeswarm.agents", "--connect", "tcp/127.0.0.1:1",
                          "--scenario", str(scenario), "--id", "0", "--zenoh-runtime",
                          "(app: (bogus: 1))"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and out.stderr.startswith("agents: error: zenoh runtime")


def _agent_threads(tmp_path: Path, setting: str | None,
                   monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Thread counts of the agent processes of a small run, mid-run."""
    if setting is None:
        monkeypatch.delenv(runtime.AGENT_ENV, raising=False)
    else:
        monkeypatch.setenv(runtime.AGENT_ENV, setting)
    me = psutil.Process()
    seen: list[int] = []

    def progress(done: int, total: int) -> None:
        if done == 5:
            seen.extend(c.num_threads() for c in me.children())

    emulate(random_scenario(2, seed=0, steps=10), tmp_path / str(setting), progress=progress)
    assert len(seen) == 2
    return seen


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_agent_processes_run_zenoh_on_one_worker_by_default(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Agent processes mid-run: the default (one worker, everything handed over to it) has
    fewer threads than Zenoh's defaults (RANGESWARM_AGENT_ZENOH_RUNTIME='')."""
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    one = _agent_threads(tmp_path, None, monkeypatch)
    zenoh_default = _agent_threads(tmp_path, "", monkeypatch)
    assert max(one) < min(zenoh_default), (one, zenoh_default)
