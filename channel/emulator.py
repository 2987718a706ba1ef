"""``emulate``: one run of the Zenoh emulator under either clock, from a Scenario to a run
directory, and ``serve``: the lockstep channel alone, for agents started elsewhere.

channel.launch does what both clocks share (the router, the children, the signals, the
summary); channel.lockstep and channel.realtime run their clocks.
"""

from __future__ import annotations

import asyncio
import math
import re
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

from rangeswarm.channel.launch import (
    VIZ,
    EmulationError,
    Interrupted,
    Setup,
    Timeouts,
    free_port,
)
from rangeswarm.channel.lockstep import LockstepRun
from rangeswarm.channel.realtime import RealtimeRun, run_drift
from rangeswarm.model.policies import resolve
from rangeswarm.net.bridge import loopback
from rangeswarm.runs.progress import ProgressBar
from rangeswarm.runs.rundir import private_dir
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.engines import require_lockstep
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.mac import Keys

__all__ = ["EmulationError", "Interrupted", "Timeouts", "emulate", "free_port", "run_key",
           "serve"]
TIMEOUTS, SERVE_TIMEOUTS = Timeouts(), Timeouts(ready=600.0)  # the defaults


def run_key(name: str) -> str:
    """A key-safe run name (letters, digits, '-', '_', '.'): the run directory's name by
    default, so that ``python -m rangeswarm.viz --run <dir name>`` finds a served run."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".")
    return cleaned or "run"


def emulate(
    scenario: Scenario,
    out: Path,
    quiet: bool = True,
    *,
    clock: str = "lockstep",
    speed: float | None = None,
    drift: Sequence[float] | None = None,
    observer: Sequence[str] | None = None,
    observer_cmd: Sequence[str] = VIZ,
    port: int | None = None,
    run: str | None = None,
    timeouts: Timeouts = TIMEOUTS,
    progress: Callable[[int, int], None] | None = None,
    express: bool = True,
    auth: bool = True,
    tls: bool = False,
    agents_per_process: int = 1,
    bundle: bool = True,
    macs: bool | None = None,
) -> Trace:
    """Run ``scenario`` on real processes under ``clock``; write ``out`` and return its Trace.

    ``clock``: "lockstep" (a barrier over each round: the trace equals the simulator's) or
    "realtime" (every agent on its own wall-clock timer, period T / ``speed`` s, default
    1; ``drift``: per-agent clock drift overriding the scenario's ``agents[i].drift``;
    both only under this clock). The channel (this process) listens on
    tcp/127.0.0.1:``port`` (a free port by default) and spawns the agent processes,
    ``agents_per_process`` agents in each (ceil(N / M) processes; crash faults act on one
    agent's process and need M = 1). observer: extra arguments of an observer to start
    before the clock (None: no observer); it is run as ``observer_cmd --connect EP --run
    RUN *observer`` and must declare the liveliness token ``swarm/<run>/ready/viz``.
    ``progress(done, total)`` is called after each completed step (default: a
    ProgressBar unless quiet). ``express`` (lockstep): Zenoh express publication of
    reports and deliveries (see bench/bench_emulator.py). Raises Interrupted on
    SIGINT/SIGTERM (when called from the main thread) and EmulationError when a child
    fails (or, in real time, nothing arrives for a while); the run directory holds the
    completed steps in both cases. ``auth`` (default; False is ``swarm run
    --insecure``): per-run Zenoh credentials for every child and an allow-list access
    control on the router (rangeswarm.net.auth); ``macs`` (default: as ``auth``): every
    message authenticated with per-run keys (rangeswarm.wire.mac); ``tls``: a TLS
    endpoint with a certificate made for the run (rangeswarm.net.auth). ``bundle``
    (lockstep): processes of several agents send one bundled report and get one bundled
    delivery per step (rangeswarm.wire.bundle); False: one message per agent each way.
    """
    if clock not in ("lockstep", "realtime"):
        raise ValueError(f"clock: lockstep or realtime, got {clock!r}")
    realtime, rate = clock == "realtime", 1.0 if speed is None else speed
    if realtime:
        if not rate > 0 or not math.isfinite(rate):
            raise ValueError(f"speed: must be positive, got {speed!r}")
        drifts = run_drift(scenario, drift)
    elif speed is not None or drift is not None:
        raise ValueError("speed and drift: only under the real-time clock (clock=\"realtime\")")
    else:
        require_lockstep(scenario, "the lockstep clock")
    if agents_per_process > 1 and scenario.faults.crashes:
        raise ValueError("agents per process > 1 works without crash faults (they act on "
                         "one agent's process)")
    resolve(scenario.policy)  # a policy that cannot be imported fails here, before any child
    listen = loopback(port or free_port())
    setup = Setup(listen.replace("tcp/", "tls/", 1) if tls else listen,
                  run or ("rt" if realtime else "r") + uuid.uuid4().hex[:12], spawn=True,
                  observer=observer, observer_cmd=observer_cmd, express=express,
                  timeouts=timeouts, auth=auth, per_process=agents_per_process,
                  bundle=bundle, keys=Keys.generate() if (auth if macs is None else macs)
                  else None, tls=tls)
    # the children read scenario.toml from it: this user's only (rangeswarm.runs.rundir)
    out = private_dir(Path(out), str(out))
    progress = progress or ProgressBar("realtime" if realtime else "emulate",
                                       enabled=not quiet)
    if realtime:
        return _execute(RealtimeRun(scenario, out, setup, rate, drifts, progress))
    return _execute(LockstepRun(scenario, out, setup, progress))


def serve(
    scenario: Scenario,
    out: Path,
    listen: str,
    quiet: bool = True,
    *,
    run: str | None = None,
    zenoh_config: str | None = None,
    wait_viz: bool = False,
    timeouts: Timeouts = SERVE_TIMEOUTS,
    progress: Callable[[int, int], None] | None = None,
    keys: Keys | None = None,
) -> Trace:
    """The channel alone (docs/deploy.md: ``python -m rangeswarm.channel``): listen on ``listen``,
    wait for the N agents started elsewhere (``python -m rangeswarm.agents --connect ...``), run the
    clock and write ``out``. The run key defaults to ``run_key(out.name)``; agents
    without ``--run`` find it from the channel's liveliness token. An agent whose
    liveliness token goes before its final report ends the run with EmulationError.
    ``wait_viz``: also wait for ``swarm/<run>/ready/viz`` before the clock starts.
    ``keys``: the run's message keys (a master key shared by the deployment, e.g.
    ``rangeswarm.wire.mac.Keys.from_env()``), or None: messages without tags.
    """
    out = Path(out)
    require_lockstep(scenario, "the lockstep clock")
    if scenario.faults.crashes:
        raise EmulationError("scheduled crashes need `emulate` (the launcher kills and "
                             "restarts the agent processes); serve cannot")
    setup = Setup(listen, run or run_key(out.resolve().name), spawn=False,
                  wait_viz=wait_viz, zenoh_config=zenoh_config, timeouts=timeouts,
                  keys=keys, auth=False)
    return _execute(LockstepRun(scenario, out, setup, progress or ProgressBar(
        "emulate", enabled=not quiet)))


def _execute(job: LockstepRun | RealtimeRun) -> Trace:
    trace = asyncio.run(job.main())
    if job.signum is not None:
        raise Interrupted(job.signum, trace)
    if isinstance(job.error, EmulationError):
        job.error.trace = trace
        raise job.error
    if job.error is not None:
        raise EmulationError(str(job.error), trace) from job.error
    return trace
