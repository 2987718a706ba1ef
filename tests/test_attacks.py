"""A local attacker against `swarm run` (lockstep), with a rogue Zenoh client on 127.0.0.1.

The rogue forges deliveries on ``deliver/<j>`` for the step it overhears, races forged
reports (an honest report, altered) and replays honest reports and deliveries, publishes a
bundle on ``report/0-1`` in a run of one agent per process and a forged EndRecord on the
telemetry key. It attacks a run with the defaults, with no credentials and then with the
credentials and keys of agent 3, read from that process's environment as any process of
the same user can (the limit docs/emulator.md states); and a run whose router has no access
control (``auth=False``), so that only the message tags stand in its way. In every case the
trace equals ``swarm simulate`` of the scenario, the recording holds every step, and what
reached a receiver is refused and counted by kind.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from emu_helpers import assert_traces_equal

from rangeswarm.channel import emulate
from rangeswarm.channel.emulator import free_port
from rangeswarm.engine.sim import simulate
from rangeswarm.net.auth import apply_client_auth
from rangeswarm.net.bridge import client_config, loopback
from rangeswarm.net.keys import key
from rangeswarm.spec.scenario import PAPER
from rangeswarm.viz.review import read_recording
from rangeswarm.wire.bundle import ReportBundle
from rangeswarm.wire.messages import Delivery, Report
from rangeswarm.wire.realtime import RtAck, RtEnd, RtMessage, RtReport
from rangeswarm.wire.telemetry import EndRecord

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]
SCENARIO = replace(PAPER, steps=1200)
TAG = 16  # bytes of tag after a tagged payload (rangeswarm.wire.mac)
MARK = "rogue"  # an extra field (receivers ignore it) by which the rogue knows its own


def body(payload: bytes) -> dict[str, Any] | None:
    """The msgpack map of a payload with or without a trailing tag (what the rogue reads)."""
    for cut in (payload, payload[:-TAG]):
        try:
            m = msgpack.unpackb(cut)
        except (ValueError, msgpack.UnpackException):
            continue
        if isinstance(m, dict):
            return m
    return None


def process_env(port: int, agent: int, timeout: float = 60.0) -> tuple[str, dict[str, str]]:
    """The run key and the environment of agent ``agent``'s process connected to ``port``,
    from /proc (its command line and its environment)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for proc in Path("/proc").iterdir():
            try:
                argv = (proc / "cmdline").read_bytes().decode().split("\0")
                if argv[argv.index("--connect") + 1] == loopback(port) and \
                        argv[argv.index("--id") + 1] == str(agent):
                    env = (proc / "environ").read_bytes().decode().split("\0")
                    return argv[argv.index("--run") + 1], dict(
                        e.partition("=")[::2] for e in env if "=" in e)
            except (OSError, ValueError, IndexError):
                continue
        time.sleep(0.01)
    raise TimeoutError(f"no process of agent {agent} on port {port}")


class Rogue:
    """The attacker's client, in a thread, until ``stop``."""

    def __init__(self, port: int, run: str, n: int, steal: int | None) -> None:
        self.port, self.run, self.n, self.steal = port, run, n, steal
        self.stop = threading.Event()
        self.sent = 0
        self.sent_while_alive = 0
        self.heard: Counter[str] = Counter()  # samples overheard, by kind of key
        self.refused_open = False  # a session without credentials was refused
        self.alive = False  # it saw the channel's liveliness token: it was in the run
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._main)

    def __enter__(self) -> Rogue:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(30)

    def _main(self) -> None:
        try:
            self._attack()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _config(self, env: dict[str, str] | None) -> zenoh.Config:
        cfg = client_config(loopback(self.port), timeout_ms=60_000)
        if env is not None:
            apply_client_auth(cfg, env)
        return cfg

    def _attack(self) -> None:
        env = None
        if self.steal is not None:
            _, env = process_env(self.port, self.steal)
            try:  # first without credentials
                zenoh.open(client_config(loopback(self.port), timeout_ms=2000)).close()
            except zenoh.ZError:
                self.refused_open = True
        # two sessions: one listens, one forges (a session hears its own puts locally)
        with zenoh.open(self._config(env)) as ear, zenoh.open(self._config(env)) as s:
            run = self.run
            step = [0]
            held: list[tuple[str, bytes]] = []  # honest payloads, replayed later

            def overheard(sample: zenoh.Sample) -> None:
                name, payload = str(sample.key_expr), sample.payload.to_bytes()
                m = body(payload)
                if m is None or m.get(MARK):
                    return  # its own forgery, back through the router
                kind = name.split("/")[2]
                self.heard[kind] += 1
                held.append((name, payload))
                if kind == "report" and isinstance(m.get("k"), int):
                    step[0] = max(step[0], m["k"])
                    forged = m | {"r": [m["r"][0] + 1.0, m["r"][1]], MARK: True}
                    s.put(name, msgpack.packb(forged))  # raced: the altered report
                    self.sent += 1

            subs = [ear.declare_subscriber(key(run, part, "**"), overheard)
                    for part in ("report", "deliver")]
            watch = ear.liveliness().declare_subscriber(
                key(run, "alive", "channel"),
                lambda sample: setattr(self, "alive", sample.kind == zenoh.SampleKind.PUT),
                history=True)
            while not self.stop.is_set():
                replays, held[:] = held[-8:], []
                self._burst(s, step[0], replays)
                time.sleep(0.001)
            for d in [*subs, watch]:
                d.undeclare()  # type: ignore[no-untyped-call]

    def _burst(self, s: zenoh.Session, k: int, replays: list[tuple[str, bytes]]) -> None:
        run, none = self.run, np.zeros(0, dtype=np.int64)
        def marked(payload: bytes) -> bytes:
            return bytes(msgpack.packb(msgpack.unpackb(payload) | {MARK: True}))

        forged = [(key(run, "deliver", j), marked(Delivery(
            k, none, np.zeros((0, 2)), none, none, np.zeros(0)).to_wire()))
            for j in range(self.n)]  # every agent hears nobody, and nobody hears it
        forged.append((key(run, "report", "0-1"), marked(ReportBundle.gather(
            [Report(i, k, (0.0, 0.0), None if k == 0 else (0.0, 0.0)) for i in (0, 1)],
        ).to_wire())))
        forged.append((key(run, "telemetry"), EndRecord(5, "completed").to_wire()))
        for name, payload in [*forged, *replays]:
            s.put(name, payload)
            self.sent += 1
            self.sent_while_alive += self.alive


def attacked_run(tmp_path: Path, steal: int | None, **kw: Any) -> tuple[Rogue, dict[str, Any]]:
    port, run = free_port(), "rtestattack"
    out = tmp_path / "run"
    with Rogue(port, run, SCENARIO.n, steal) as rogue:
        trace = emulate(SCENARIO, out, port=port, run=run,
                        observer=["--record", str(out / "session.rrd")], **kw)
    assert rogue.error is None, rogue.error
    assert rogue.sent_while_alive > 0  # it attacked while the run was on
    assert_traces_equal(trace, simulate(SCENARIO))
    assert read_recording(out / "session.rrd").trace.steps == SCENARIO.steps
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed"
    return rogue, summary


def test_defaults_with_a_compromised_agents_credentials(tmp_path: Path) -> None:
    """Agent 3's credentials: the allow-list lets it hear nothing of the others and drops
    everything it forges, so nothing reaches the channel, the agents or the observer."""
    rogue, summary = attacked_run(tmp_path, steal=3)
    assert rogue.refused_open  # and no session at all without credentials
    assert rogue.heard == Counter()  # no report, no delivery: no step, no secret to learn
    assert summary["rejected"] == {} and summary["rejected_by_agents"] == {}


def test_only_message_tags_stand_in_the_way(tmp_path: Path) -> None:
    """No access control: the rogue hears every report and delivery, races and replays;
    each forged message is refused for its tag and each replay as out of step."""
    rogue, summary = attacked_run(tmp_path, steal=None, auth=False, macs=True)
    assert rogue.heard["report"] > 0 and rogue.heard["deliver"] > 0
    rejected, by_agents = summary["rejected"], summary["rejected_by_agents"]
    assert rejected["forged"] > 0  # altered reports
    assert rejected["unexpected_bundle"] > 0  # report/0-1: no process runs agents 0-1
    assert rejected.get("duplicate", 0) + rejected.get("wrong_step", 0) > 0  # replays
    assert by_agents["forged"] > 0  # deliveries
    assert by_agents["out_of_step"] > 0  # replayed deliveries
    log = (tmp_path / "run" / "logs" / "observer.log").read_text()
    assert "refused telemetry messages: forged" in log  # the EndRecords


class RtRogue(Rogue):
    """The attacker of a real-time run: agent 3's credentials and keys if ``steal``, else
    none (then the router has no access control). It forges the end of the run, messages
    and acks to every agent, reports of agent 0, and telemetry."""

    def _attack(self) -> None:
        env = None
        if self.steal is not None:
            self.run, env = process_env(self.port, self.steal)
        with zenoh.open(self._config(env)) as s:
            while self.steal is None and not self.stop.is_set():  # find the run's key
                for reply in s.liveliness().get("swarm/*/alive/channel", timeout=0.5):
                    if reply.ok is not None:
                        self.run = str(reply.ok.key_expr).split("/")[1]
                        break
                else:
                    continue
                break
            run, far = self.run, np.array([50.0, 50.0])
            watch = s.liveliness().declare_subscriber(
                key(run, "alive", "channel"),
                lambda sample: setattr(self, "alive", sample.kind == zenoh.SampleKind.PUT),
                history=True)
            k = 0
            while not self.stop.is_set():
                k += 1
                forged = [(key(run, "rt", "end"), RtEnd(0).to_wire()),
                          (key(run, "rt", "report", 0), RtReport(0, k, time.time(), far).to_wire()),
                          (key(run, "telemetry"), EndRecord(5, "completed").to_wire())]
                for j in range(self.n):
                    forged += [(key(run, "rt", "deliver", j),
                                RtMessage((j + 1) % self.n, k, far, -1).to_wire()),
                               (key(run, "rt", "deliver", j),
                                RtAck(k, np.zeros(0, dtype=np.int64), np.zeros(0)).to_wire())]
                for name, payload in forged:
                    s.put(name, payload)
                    self.sent += 1
                    self.sent_while_alive += self.alive
                time.sleep(0.002)
            watch.undeclare()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("steal", [3, None], ids=["defaults-agent-3", "tags-only"])
def test_realtime_run_under_attack(steal: int | None, tmp_path: Path) -> None:
    """Real time: nothing forged reaches the trace (every move is an honest one, the team
    reaches consensus), no agent is ended early, the recording is whole; what reached the
    channel is counted as forged."""
    scenario = replace(PAPER, steps=300)
    port, out = free_port(), tmp_path / "run"
    kw: dict[str, Any] = {} if steal is not None else {"auth": False, "macs": True}
    with RtRogue(port, "", scenario.n, steal) as rogue:
        trace = emulate(scenario, out, clock="realtime", speed=5.0, port=port,
                                 observer=["--record", str(out / "session.rrd")], **kw)
    assert rogue.error is None, rogue.error
    assert rogue.sent_while_alive > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["agent_exit_codes"] == [0] * 4
    moves = np.hypot(*np.moveaxis(np.diff(trace.positions, axis=0), -1, 0))
    # every recorded move is an honest one (a report lost under load leaves NaN, no move)
    assert np.nanmax(moves) <= scenario.gamma * scenario.T * (1 + 1e-9)
    if summary["representative"]:  # the model held: the team converged as in any run
        assert summary["final_spread"] < 1e-3
    assert read_recording(out / "session.rrd").trace.steps == scenario.steps
    if steal is None:
        assert set(summary["rejected"]) == {"forged"}
        assert summary["rejected_by_agents"]["forged"] > 0  # messages, acks, ends
    else:  # nothing reached anyone (late honest messages are out of step in real time)
        assert summary["rejected"] == {}
        assert set(summary["rejected_by_agents"]) <= {"out_of_step"}
