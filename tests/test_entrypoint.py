"""The container entrypoint maps SWARM_* variables onto the documented command lines."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.entrypoint import EntrypointError, agent_id, command, replica_index

ENTRYPOINT = Path(__file__).resolve().parents[1] / "deploy" / "entrypoint.py"


def no_dns() -> str:
    raise AssertionError("the replica name must not be looked up when SWARM_AGENT_ID is set")


def test_defaults() -> None:
    assert command("channel", {})[1:] == ["-m", "channel", "--scenario",
                                          "/scenarios/paper.toml", "--listen",
                                          "tcp/0.0.0.0:7447", "--out", "/runs/run"]
    assert command("agent", {}, lambda: "p-agents-1.p_default")[-2:] == ["--id", "0"]


def test_explicit_id_wins_and_offset_shifts_replicas() -> None:
    assert agent_id({"SWARM_AGENT_ID": "7", "SWARM_AGENT_ID_OFFSET": "3"}, no_dns) == 7
    assert agent_id({"SWARM_AGENT_ID": "", "SWARM_AGENT_ID_OFFSET": "3"},
                    lambda: "proj-agents-2") == 4


@pytest.mark.parametrize(("name", "index"), [("proj-agents-12", 12), ("proj_agents_3", 3),
                                             ("a-b-c-agents-5.net-x_default", 5)])
def test_replica_index(name: str, index: int) -> None:
    assert replica_index(name) == index


def test_errors_name_the_variable() -> None:
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID"):
        replica_index("3f2a9c0d1e7b")  # a bare container id: no replica number
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID: must be an integer"):
        agent_id({"SWARM_AGENT_ID": "one", "SWARM_AGENT_ID_OFFSET": "0"})
    with pytest.raises(EntrypointError, match="SWARM_AGENT_ID_OFFSET: must be >= 0"):
        command("agent", {"SWARM_AGENT_ID_OFFSET": "-1"}, lambda: "p-agents-1")
    with pytest.raises(EntrypointError, match="role"):
        command("router", {})


def test_zenoh_config_and_remote_router_are_passed_through() -> None:
    env = {"SWARM_CONNECT": "tcp/10.1.2.3:7447", "SWARM_ZENOH_CONFIG": "/etc/zenoh.json5",
           "SWARM_AGENT_ID": "1", "SWARM_RUN": "r9", "OTHER": "ignored"}
    argv = command("agent", env, no_dns)
    assert argv[1:] == ["-m", "agents", "--connect", "tcp/10.1.2.3:7447", "--scenario",
                        "/scenarios/paper.toml", "--id", "1",
                        "--zenoh-config", "/etc/zenoh.json5"]
    assert command("viz", env)[-3:-2] == ["/runs/r9/session.rrd"]


def test_main_execs_the_role_with_its_arguments(tmp_path: Path) -> None:
    fake = tmp_path / "viz"
    fake.mkdir()
    (fake / "__main__.py").write_text("import json, sys\nprint(json.dumps(sys.argv[1:]))\n")
    env = {"PATH": os.environ.get("PATH", ""), "PYTHONPATH": str(tmp_path),
           "SWARM_RUN": "r2", "SWARM_CONNECT": "tcp/127.0.0.1:1"}
    proc = subprocess.run([sys.executable, str(ENTRYPOINT), "viz"], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == ["--connect", "tcp/127.0.0.1:1", "--run", "r2",
                                       "--record", "/runs/r2/session.rrd"]
    bad = subprocess.run([sys.executable, str(ENTRYPOINT), "router"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "role" in bad.stderr
