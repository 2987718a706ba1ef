"""``emulate_realtime``: the emulator under a wall-clock (``swarm run --clock realtime``).

The channel hosts the router, spawns one ``python -m agents.realtime`` process per agent,
waits for their ready tokens and publishes ``RtStart`` (a common epoch a little ahead, the
speed). From then on there is no barrier: each agent ticks on its own timer and the channel
handles each report on arrival (``RtWorld``): deliveries judged against the latest known
positions, acks, energy, latency. When every agent's step-K report is in, the channel
retires its liveliness token (the agents leave) and writes the run directory; on
SIGINT/SIGTERM or a failed child it stops every child and writes the completed steps.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from channel.bridge import Inbox, Liveliness, key, loopback, publisher, router_config
from channel.emulator import EmulationError, Interrupted, free_port
from channel.procs import Children
from channel.rtworld import RtWorld
from rangeswarm.progress import ProgressBar
from rangeswarm.rtwire import RtReport, RtStart, RtWireError, decode_report
from rangeswarm.scenario import Scenario, to_toml
from rangeswarm.trace import Trace

LEAD = 0.3  # s between RtStart and the epoch t0 (every agent has it by then)


class _RtChildren(Children):
    """Children whose agents are ``python -m agents.realtime`` processes."""

    def __init__(self, log_dir: Path, drift: Sequence[float]) -> None:
        super().__init__(log_dir)
        self.drift = drift

    def _agent_cmd(self, ids: Sequence[int]) -> list[str]:
        connect, run, scenario_path, _ = self._agent_args
        (i,) = ids
        return [sys.executable, "-m", "agents.realtime", "--connect", connect, "--run", run,
                "--id", str(i), "--scenario", str(scenario_path),
                f"--drift={self.drift[i]!r}"]


def check_drift(drift: Sequence[float] | None, n: int) -> list[float]:
    """Per-agent relative clock drift: none, one value for all, or one per agent, each in
    (-0.5, 0.5) (a period of (T / speed) * (1 + drift))."""
    values = [0.0] if not drift else [float(x) for x in drift]
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise ValueError(f"drift: expected 1 or {n} values, got {len(values)}")
    bad = [x for x in values if not -0.5 < x < 0.5]
    if bad:
        raise ValueError(f"drift: each value must lie in (-0.5, 0.5), got {bad[0]!r}")
    return values


def emulate_realtime(scenario: Scenario, out: Path, *, speed: float = 1.0,
                     drift: Sequence[float] | None = None, port: int | None = None,
                     ready_timeout: float = 60.0, quiet: bool = True) -> Trace:
    """Run ``scenario`` in real time at ``speed`` (period T / speed s); write ``out``.

    Raises Interrupted on SIGINT/SIGTERM (main thread) and EmulationError when a child
    fails or nothing arrives for a while; the run directory holds the completed steps."""
    if not speed > 0 or not np.isfinite(speed):
        raise ValueError(f"speed: must be positive, got {speed!r}")
    drifts = check_drift(drift, scenario.n)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.toml").write_text(to_toml(scenario))
    return asyncio.run(_main(scenario, out, speed, drifts, port or free_port(),
                             ready_timeout, quiet))


async def _main(scenario: Scenario, out: Path, speed: float, drift: list[float], port: int,
                ready_timeout: float, quiet: bool) -> Trace:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    signals: list[int] = []

    def on_signal(signum: int) -> None:
        signals.append(signum)
        task.cancel()

    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
    world = RtWorld(scenario)
    run, listen = "rt" + uuid.uuid4().hex[:12], loopback(port)
    children = _RtChildren(out / "logs", drift)
    started = time.time()
    t0 = float("nan")
    reason, error = "completed", None
    n, K = scenario.n, scenario.steps

    def decode(b: bytes, key_expr: str) -> RtReport:
        rep = decode_report(b, n, K)
        if not key_expr.endswith(f"/{rep.agent}"):
            raise RtWireError(f"report of agent {rep.agent} on {key_expr}", "i")
        return rep

    inbox: Inbox[RtReport] = Inbox(loop, decode, 1 << 16, "channel")
    try:
        with zenoh.open(router_config(listen)) as session:
            token = session.liveliness().declare_token(key(run, "alive", "channel"))
            ready = Liveliness(loop)
            decl = [session.liveliness().declare_subscriber(
                        key(run, "ready", "agent", "*"), ready.callback, history=True),
                    session.declare_subscriber(key(run, "rt", "report", "*"), inbox.handler())]
            pubs = [publisher(session, key(run, "rt", "deliver", i)) for i in range(n)]
            start_pub = publisher(session, key(run, "rt", "start"))
            children.start_agents(n, listen, run, out / "scenario.toml", True)
            watch = asyncio.create_task(children.watch(lambda i: world.last_k[i] >= K))
            try:
                async with asyncio.timeout(ready_timeout):
                    while len(ready.alive) < n:
                        await _either(ready.wait_change(), watch)
            except TimeoutError:
                raise EmulationError(f"only {len(ready.alive)} of {n} agents ready within "
                                     f"{ready_timeout:g} s") from None
            t0 = time.time() + LEAD
            start_pub.put(RtStart(t0, speed).to_wire())
            quiet_limit = max(5.0, 50 * scenario.T / speed)
            bar, shown = ProgressBar("realtime", enabled=not quiet), 0
            while not world.final:
                try:
                    async with asyncio.timeout(quiet_limit):
                        rep = await _either(inbox.get(), watch)
                except TimeoutError:
                    raise EmulationError(f"no report for {quiet_limit:g} s; agents at steps "
                                         f"{world.last_k.tolist()}") from None
                for j, msg in world.on_report(rep, time.time(), t0):
                    pubs[j].put(msg.to_wire())
                if world.completed != shown:
                    shown = world.completed
                    bar(shown, K)
            token.undeclare()  # type: ignore[no-untyped-call]
            await children.wait_agents(5.0)
            watch.cancel()
            del decl
    except asyncio.CancelledError:
        if not signals:
            raise
        reason = "interrupted"
    except EmulationError as exc:
        reason, error = "failed", exc
    except Exception as exc:  # a child failed (ChildFailed) or Zenoh
        reason, error = "failed", EmulationError(str(exc))
    finally:
        children.stop()
        codes = [c.proc.returncode for c in children.agents]
        trace = _write(world, out, speed, drift, t0, started, reason, codes, inbox.rejected)
    if signals:
        raise Interrupted(signals[0], trace)
    if error is not None:
        error.trace = trace
        raise error
    return trace


async def _either(aw: Any, watch: asyncio.Task[None]) -> Any:
    """Await ``aw`` unless the children's watch fails first (its exception is raised)."""
    fut = asyncio.ensure_future(aw)
    done, _ = await asyncio.wait({fut, watch}, return_when=asyncio.FIRST_COMPLETED)
    if fut not in done:
        fut.cancel()
        watch.result()
        raise EmulationError("children watch ended")
    return fut.result()


def _write(world: RtWorld, out: Path, speed: float, drift: list[float], t0: float,
           started: float, reason: str, codes: list[int | None], malformed: int) -> Trace:
    trace = world.trace()
    arrays = trace.arrays() | world.extra_arrays()
    np.savez_compressed(out / "trace.npz", **arrays)  # type: ignore[arg-type]
    summary: dict[str, Any] = trace.summary() | world.latency_summary() | {
        "engine": "emulator", "clock": "realtime", "speed": speed, "drift": drift,
        "period_s": world.scenario.T / speed, "reason": reason,
        "stale_reports": world.ignored, "skipped_steps": world.skipped,
        "malformed_reports": malformed, "agent_exit_codes": codes,
        "elapsed_s": time.time() - started,
        "epoch": None if not np.isfinite(t0) else t0}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return trace
