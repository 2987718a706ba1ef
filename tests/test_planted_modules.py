"""Planted modules never run in a run's children, and the children run the launcher's code.

A ``msgpack.py``, ``numpy.py`` and ``zenoh.py`` are planted in the checkout root (a
checkout whose ``rangeswarm`` is this one's, found by the launcher at the end of its path,
as an install would) or in the directory the run is started from. A lockstep run with its
recorder, started from there, must complete with none of them imported anywhere (each
would leave a mark), and every agent must import this checkout's rangeswarm package (a
policy module, named by dotted path and found in the launch directory as usual, notes the
package each process imported).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import rangeswarm
from rangeswarm.spec.scenario import PAPER, to_toml

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]
PLANTED = ("msgpack", "numpy", "zenoh")
PLANT = "import os\nopen(os.path.join({marks!r}, '{name}-%d' % os.getpid()), 'w').close()\n"
PROBE = """
import json, os, rangeswarm
with open(os.path.join({marks!r}, 'probe-%d' % os.getpid()), 'w') as f:
    json.dump(os.path.realpath(os.path.dirname(rangeswarm.__file__)), f)
def policy(plan):
    return plan.initial_range.copy()
"""
LAUNCH = """
import sys
sys.path.append(sys.argv[1])  # the checkout, after site-packages (as an install puts it)
from rangeswarm.channel import emulate
from rangeswarm.spec.scenario import load
out = sys.argv[3]
emulate(load(sys.argv[2]), out, observer=["--record", out + "/session.rrd"])
"""


@pytest.mark.parametrize("where", ["checkout", "launch-dir"])
def test_planted_modules_never_run_in_children(where: str, tmp_path: Path) -> None:
    checkout, launch, marks = tmp_path / "checkout", tmp_path / "launch", tmp_path / "marks"
    for d in (checkout, launch, marks):
        d.mkdir()
    ours = Path(rangeswarm.__file__).resolve().parent
    (checkout / "rangeswarm").symlink_to(ours, target_is_directory=True)
    for name in PLANTED:
        (checkout if where == "checkout" else launch).joinpath(f"{name}.py").write_text(
            PLANT.format(marks=str(marks), name=name))
    (launch / "probe_policy.py").write_text(PROBE.format(marks=str(marks)))
    scenario = launch / "s.toml"
    scenario.write_text(to_toml(replace(PAPER, steps=20).with_policy("probe_policy:policy")))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([sys.executable, "-P", "-c", LAUNCH, str(checkout), str(scenario),
                           str(tmp_path / "run")], cwd=launch, env=env, capture_output=True,
                          text=True, timeout=200)
    planted = sorted(p.name for p in marks.iterdir() if not p.name.startswith("probe-"))
    assert planted == [], (planted, done.stderr[-2000:])
    assert done.returncode == 0, done.stderr[-2000:]
    imported = [json.loads(p.read_text()) for p in marks.glob("probe-*")]
    assert len(imported) == 1 + PAPER.n  # the launcher and every agent
    assert set(imported) == {str(ours)}  # this checkout's package, in every process
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["recording"]["complete"] is True  # the recorder ran too
