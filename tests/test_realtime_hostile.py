"""Hostile input under the real-time clock: a client (no credentials, no keys: the router
runs without access control here) floods the report keys during a run with garbage, wrong
types, reports on another agent's key and impossible moves; the channel rejects and counts
them by kind (with message tags: every one is ``forged``), and none of them reaches the
trace. And the default credentials / --tls under the real-time clock."""

from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from machine import skip_unless_representative, wait_for

from rangeswarm.channel.emulator import emulate, free_port
from rangeswarm.net.auth import Credentials, agent_user, apply_client_auth
from rangeswarm.net.bridge import client_config, loopback, publisher, router_config
from rangeswarm.net.keys import key
from rangeswarm.spec.scenario import load
from rangeswarm.wire.realtime import RtReport

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def flood(port: int, n: int, steps: int, stop: threading.Event, sent: list[int]) -> None:
    """Publish bad reports on every agent's report key until ``stop``."""
    with zenoh.open(client_config(loopback(port))) as s:
        run = None
        while run is None and not stop.is_set():
            for reply in s.liveliness().get("swarm/*/alive/channel", timeout=0.5):
                if reply.ok is not None:
                    run = str(reply.ok.key_expr).split("/")[1]
        if run is None:
            return
        pubs = [publisher(s, key(run, "rt", "report", i)) for i in range(n)]
        paper = load("paper")
        started: list[float] = []  # no access control here: the fuzzer sees the start
        watch = s.declare_subscriber(key(run, "rt", "start"),
                                     lambda _: started.append(time.monotonic()))
        while not stop.is_set():
            # an impossible move is refused only once the agent's first report is in
            # (without tags a forged first report would be taken: --insecure)
            far = bool(started) and time.monotonic() > started[0] + 1.0
            for i, pub in enumerate(pubs):
                j = (i + 1) % n
                here = np.array(paper.agents[i].position)
                for payload in (
                    os.urandom(24),  # garbage
                    msgpack.packb({"kind": "rt-report", "i": "one", "k": 1}),  # wrong type
                    RtReport(j, steps, time.time(), here).to_wire(),  # j's report, i's key
                    *[RtReport(i, steps, time.time(), here + 1e3).to_wire()] * far,  # too far
                ):
                    pub.put(payload)
                    sent[0] += 1
            time.sleep(0.05)
        watch.undeclare()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("macs", [False, True], ids=["insecure", "tagged"])
def test_forged_and_malformed_reports_are_rejected_and_never_reach_the_trace(
        macs: bool, tmp_path: Path) -> None:
    scenario = dataclasses.replace(load("paper"), steps=200)
    port, stop, sent = free_port(), threading.Event(), [0]
    fuzzer = threading.Thread(target=flood, args=(port, scenario.n, scenario.steps, stop, sent))
    fuzzer.start()
    try:
        trace = emulate(scenario, tmp_path / "run", clock="realtime", speed=10.0, port=port,
                                 auth=False, macs=macs)
    finally:
        stop.set()
        fuzzer.join(10)
    assert sent[0] > 100  # bursts of 3 or 4 bad reports per agent, 20 per second
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["agent_exit_codes"] == [0] * 4
    rejected = summary["rejected"]
    for kind in ("forged",) if macs else ("garbage", "impersonation", "too_far"):
        assert rejected.get(kind, 0) > 0, (kind, rejected)
    if macs:
        assert set(rejected) == {"forged"}, rejected
    assert summary["malformed_reports"] == sum(rejected.values())
    # every recorded move is an honest one: at most gamma T per own step
    moves = np.hypot(*np.moveaxis(np.diff(trace.positions, axis=0), -1, 0))
    assert moves.max() <= scenario.gamma * scenario.T * (1 + 1e-9)
    if summary["final_spread"] >= 1e-3:  # the honest team still reaches consensus
        skip_unless_representative(summary)
    assert summary["final_spread"] < 1e-3


@pytest.mark.system("openssl")
def test_authenticated_realtime_run_over_tls(tmp_path: Path) -> None:
    """--auth --tls under the real-time clock: the router listens on a TLS endpoint only,
    every child has its own credentials and trusts the run's CA, and the run completes."""
    scenario = dataclasses.replace(load("paper"), steps=200)
    port = free_port()
    emulate(scenario, tmp_path / "run", clock="realtime", speed=10.0, port=port, tls=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["agent_exit_codes"] == [0] * 4
    assert summary["steps"] == 200
    if summary["final_spread"] >= 1e-3:
        skip_unless_representative(summary)
    assert summary["final_spread"] < 1e-3
    with pytest.raises(zenoh.ZError):  # nothing listens on plain TCP
        zenoh.open(client_config(loopback(port), timeout_ms=300)).close()
    logs = " ".join(p.read_text() for p in (tmp_path / "run" / "logs").iterdir())
    assert "password" not in logs.lower()


def test_realtime_access_control_refuses_other_agents_keys() -> None:
    run = "rtestrtacl"
    creds = Credentials.generate(run, 3, realtime=True)
    ep = loopback(free_port())
    got: list[str] = []
    with creds.router(router_config(ep)) as cfg:
        router = zenoh.open(cfg)
    with router:
        sub = router.declare_subscriber(key(run, "**"), lambda s: got.append(str(s.key_expr)))
        user = agent_user(0)
        cfg = client_config(ep, timeout_ms=5000)
        apply_client_auth(cfg, creds.env(user))
        with zenoh.open(cfg) as s:
            for forged in (key(run, "rt", "report", 1), key(run, "rt", "deliver", 1),
                           key(run, "rt", "start"), key(run, "rt", "end")):
                s.put(forged, b"x")
            s.put(key(run, "rt", "report", 0), b"x")  # last: in order after the others
            assert wait_for(lambda: bool(got))
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert got == [key(run, "rt", "report", 0)]
