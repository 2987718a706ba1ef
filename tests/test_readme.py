"""The README's promises: two newcomer commands, CI runs the test command, the example parses."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from rangeswarm.spec.scenario import parse

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


VENV = "python3 -m venv .venv && . .venv/bin/activate && "  # Debian's Python refuses a bare pip


def test_readme_has_exactly_two_shell_commands() -> None:
    blocks = re.findall(r"```sh\n(.*?)```", README, flags=re.S)
    assert len(blocks) == 2
    run, test = (b.strip() for b in blocks)
    assert "\n" not in run and "\n" not in test  # each one line, pasted as it is
    assert run.startswith(VENV + "pip install -e . && ") and run.endswith("swarm run paper")
    assert test.startswith(VENV + 'pip install -e ".[test,dev,cluster,docs]" && ')
    assert "python -m pytest" in test


def test_ci_runs_the_readme_test_command() -> None:
    test = re.findall(r"```sh\n(.*?)```", README, flags=re.S)[1].strip()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test in ci


def test_readme_scenario_example_is_valid() -> None:
    example = re.search(r"```toml\n(.*?)```", README, flags=re.S)
    assert example is not None
    scenario = parse(tomllib.loads(example.group(1)))
    assert scenario.name == "paper" and scenario.policy == "alg1" and scenario.n == 1
