"""compose.yaml is valid for real compose implementations (their ``config`` command, which
needs no container engine) and resolves to the documented contract; broken copies are
rejected. Runs with every implementation found: compose v2 (the ``compose-go`` wheel, a
test dependency, or the docker plugin) and v1 (Debian's docker-compose); fails if none."""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from project_files import project_module

command = project_module("deploy/entrypoint.py").command

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "compose.yaml"


def implementations() -> dict[str, list[str]]:
    """Every compose implementation found here, by name.

    v2: the Go binary of the ``compose-go`` wheel (a test dependency; its Python wrapper
    script loses the exit status, so the binary is called directly) or the docker plugin;
    v1: Debian's ``docker-compose`` 1.x (apt-get install docker-compose).
    """
    found: dict[str, list[str]] = {}
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):
        binary = Path(str(importlib.metadata.distribution("compose-go")
                          .locate_file("compose/docker-compose")))
        if binary.is_file():
            found["v2"] = [str(binary)]
    if "v2" not in found and shutil.which("docker") and subprocess.run(
            ["docker", "compose", "version"], capture_output=True, timeout=60).returncode == 0:
        found["v2"] = ["docker", "compose"]
    for folder in os.get_exec_path():
        candidate = Path(folder) / "docker-compose"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            out = subprocess.run([str(candidate), "version"], capture_output=True, text=True,
                                 timeout=60).stdout
            if out.startswith("docker-compose version 1."):
                found["v1"] = [str(candidate)]
                break
    return found


TOOLS = implementations()
NAMES = sorted(TOOLS) or ["none"]


@pytest.fixture(params=NAMES)
def tool(request: pytest.FixtureRequest) -> list[str]:
    if not TOOLS:
        pytest.fail("no compose implementation found: pip install compose-go "
                    "(test extra) or apt-get install docker-compose")
    return TOOLS[request.param]


def config(tool: list[str], path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    """``compose -f PATH config`` with only PATH/HOME and the given SWARM_* variables."""
    clean = {k: os.environ[k] for k in ("PATH", "HOME") if k in os.environ}
    return subprocess.run([*tool, "-f", str(path), "config"], capture_output=True,
                          text=True, cwd=path.parent, env={**clean, **env}, timeout=60)


def resolved(tool: list[str], **env: str) -> dict[str, Any]:
    proc = config(tool, COMPOSE, **env)
    assert proc.returncode == 0, proc.stderr
    doc = yaml.safe_load(proc.stdout)
    assert isinstance(doc, dict)
    return doc


def volume_targets(service: dict[str, Any]) -> set[str]:
    """Container paths of a service's mounts (short "src:dst[:mode]" or long syntax)."""
    out = set()
    for v in service["volumes"]:
        out.add(v["target"] if isinstance(v, dict) else str(v).split(":")[1])
    return out


def environment(service: dict[str, Any]) -> dict[str, str]:
    env = service["environment"]
    if isinstance(env, list):  # some implementations print KEY=VALUE lists
        env = dict(item.split("=", 1) for item in env)
    return {k: "" if v is None else str(v) for k, v in env.items()}


def test_compose_file_resolves_to_the_contract(tool: list[str]) -> None:
    doc = resolved(tool)
    services = doc["services"]
    assert set(services) == {"channel", "agents", "viz"}
    assert len({s["image"] for s in services.values()}) == 1  # one image for every role
    for s in services.values():
        assert volume_targets(s) == {"/runs", "/scenarios"}
    assert int(services["agents"]["deploy"]["replicas"]) == 4
    ports = services["channel"]["ports"]
    assert any("7447" in str(p) for p in ports)

    def argv(name: str, replica: str = "rangeswarm-agents-3") -> list[str]:
        role = services[name]["command"][0]
        return command(role, environment(services[name]), lambda: replica)[1:]

    assert argv("channel") == ["-m", "rangeswarm.channel", "--scenario", "/scenarios/paper.toml",
                               "--listen", "tcp/0.0.0.0:7447", "--out", "/runs/run",
                               "--wait-viz"]  # the file runs a viz service
    assert argv("agents") == ["-m", "rangeswarm.agents", "--connect", "tcp/channel:7447",
                              "--scenario", "/scenarios/paper.toml", "--id", "2"]
    assert argv("viz") == ["-m", "rangeswarm.viz", "--connect", "tcp/channel:7447", "--run", "run",
                           "--record", "/runs/run/session.rrd"]


def test_the_same_file_serves_a_remote_agent_host(tool: list[str]) -> None:
    doc = resolved(tool, SWARM_CONNECT="tcp/router.example:7447", SWARM_AGENTS="6",
                   SWARM_AGENT_ID_OFFSET="4", SWARM_RUN="demo")
    agents = doc["services"]["agents"]
    assert int(agents["deploy"]["replicas"]) == 6
    argv = command("agent", environment(agents), lambda: "rangeswarm_agents_1")
    assert argv[argv.index("--connect") + 1] == "tcp/router.example:7447"
    assert argv[argv.index("--id") + 1] == "4"  # first replica of this host, offset 4


BROKEN = {
    "unknown key": ('    command: ["viz"]', '    comand: ["viz"]'),
    "bad replicas": ("replicas: ${SWARM_AGENTS:-4}", "replicas: many"),
    "missing dependency": ("      - channel\n\n  viz:", "      - chanel\n\n  viz:"),
    "yaml syntax": ("services:\n", "services: [\n"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_copies_are_rejected(tool: list[str], case: str, tmp_path: Path) -> None:
    old, new = BROKEN[case]
    text = COMPOSE.read_text()
    assert old in text, f"the mutation {case!r} no longer applies to compose.yaml"
    (tmp_path / "scenarios").mkdir()
    broken = tmp_path / "compose.yaml"
    broken.write_text(text.replace(old, new, 1))
    proc = config(tool, broken)
    assert proc.returncode != 0, f"{case}: accepted:\n{proc.stdout}"


def test_an_unusable_replica_count_from_the_environment_is_rejected(tool: list[str]) -> None:
    assert config(tool, COMPOSE, SWARM_AGENTS="lots").returncode != 0


def test_the_run_key_reaches_every_service(tool: list[str]) -> None:
    """SWARM_RUN_KEY (docs/deploy.md, Security) becomes RANGESWARM_RUN_KEY everywhere."""
    doc = resolved(tool, SWARM_RUN_KEY="ab" * 32)
    for service in doc["services"].values():
        assert environment(service)["RANGESWARM_RUN_KEY"] == "ab" * 32
    for service in resolved(tool)["services"].values():  # unset: empty, no tags
        assert environment(service).get("RANGESWARM_RUN_KEY", "") == ""
