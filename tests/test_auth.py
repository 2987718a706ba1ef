"""`swarm run --auth`: per-run Zenoh credentials and access control (loopback). A client
with wrong or no credentials cannot join; an agent publishing under another agent's key
(or declaring its ready token) is refused by the router; an authenticated run, observer
included, still equals the simulator."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh
from emu_helpers import assert_traces_equal
from machine import wait_for

from rangeswarm.channel import emulate
from rangeswarm.channel.emulator import free_port
from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.net.auth import Credentials, Tls, agent_user, apply_client_auth
from rangeswarm.net.bridge import loopback, router_config
from rangeswarm.net.keys import key
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, to_toml

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
RUN = "rtestauth"


def client(ep: str, user: str | None, password: str | None) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([ep]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if user is not None and password is not None:
        apply_client_auth(cfg, {"RANGESWARM_ZENOH_USER": user,
                                "RANGESWARM_ZENOH_PASSWORD": password})
    return cfg


def test_wrong_credentials_cannot_join_and_other_keys_are_refused() -> None:
    creds = Credentials.generate(RUN, 3)
    ep = loopback(free_port())
    got: list[str] = []
    tokens: list[str] = []
    with creds.router(router_config(ep)) as cfg:
        router = zenoh.open(cfg)
    with router:
        sub = router.declare_subscriber(key(RUN, "**"), lambda s: got.append(str(s.key_expr)))
        live = router.liveliness().declare_subscriber(
            key(RUN, "ready", "**"), lambda s: tokens.append(str(s.key_expr)))
        for user, password in [(agent_user(0), "wrong"), ("intruder", "x"), (None, None)]:
            with pytest.raises(zenoh.ZError):
                zenoh.open(client(ep, user, password))
        user = agent_user(0)
        with zenoh.open(client(ep, user, creds.passwords[user])) as s:
            s.put(key(RUN, "report", 1), b"someone else's")
            s.put(key(RUN, "deliver", 1), b"forged delivery")
            forged = s.liveliness().declare_token(key(RUN, "ready", "agent", 2))
            own = s.liveliness().declare_token(key(RUN, "ready", "agent", 0))
            s.put(key(RUN, "report", 0), b"own")  # last: what came before is in when it is
            assert wait_for(lambda: bool(got) and bool(tokens))
            own.undeclare()  # type: ignore[no-untyped-call]
            forged.undeclare()  # type: ignore[no-untyped-call]
        sub.undeclare()  # type: ignore[no-untyped-call]
        live.undeclare()  # type: ignore[no-untyped-call]
    assert got == [key(RUN, "report", 0)]
    assert set(tokens) == {key(RUN, "ready", "agent", 0)}


def test_authenticated_run_equals_simulator(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=60)
    trace = emulate(scenario, tmp_path / "run", auth=True)
    assert_traces_equal(trace, simulate(scenario))
    logs = " ".join(p.read_text() for p in (tmp_path / "run" / "logs").iterdir())
    assert "password" not in logs.lower()


def test_swarm_run_auth_with_observer(tmp_path: Path) -> None:
    path = tmp_path / "short.toml"
    path.write_text(to_toml(replace(PAPER, steps=30)))
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet", "--auth"]) == 0
    assert (tmp_path / "run" / "session.rrd").is_file()
    assert_traces_equal(load_run(tmp_path / "run"), simulate(replace(PAPER, steps=30)))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed"


@pytest.mark.system("openssl")
def test_tls_endpoint_trusts_only_the_run_ca() -> None:
    tls = Tls.generate()
    ep = f"tls/127.0.0.1:{free_port()}"
    cfg = router_config(ep)
    tls.router(cfg)
    got: list[bytes] = []
    with zenoh.open(cfg) as router:
        sub = router.declare_subscriber("t/**", lambda s: got.append(s.payload.to_bytes()))
        with pytest.raises(zenoh.ZError):
            zenoh.open(client(ep, None, None))  # no CA: the certificate is not trusted
        trusted = client(ep, None, None)
        apply_client_auth(trusted, tls.env())
        with zenoh.open(trusted) as s:
            s.put("t/x", b"over tls")
            assert wait_for(lambda: bool(got))
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert got == [b"over tls"]


@pytest.mark.system("openssl")
def test_authenticated_tls_run_equals_simulator(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=40)
    trace = emulate(scenario, tmp_path / "run", auth=True, tls=True)
    assert_traces_equal(trace, simulate(scenario))


def test_packed_processes_are_secured_by_default_over_tls(tmp_path: Path) -> None:
    """--tls with --agents-per-process: every packed process has its own user (and the
    run's CA), the allow-list covers its block, and the run equals the simulator."""
    scenario = replace(PAPER, steps=40)
    trace = emulate(scenario, tmp_path / "run", tls=True, agents_per_process=2)
    assert_traces_equal(trace, simulate(scenario))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["authenticated"] == {"credentials": True, "messages": True}
    assert summary["taken"] == {"bundle": 2 * 41}


def test_packed_process_may_use_only_its_own_block() -> None:
    creds = Credentials.generate(RUN, [(0, 1), (2, 3)])
    ep = loopback(free_port())
    got: list[str] = []
    with creds.router(router_config(ep)) as cfg:
        router = zenoh.open(cfg)
    with router:
        sub = router.declare_subscriber(key(RUN, "report", "*"),
                                        lambda s: got.append(str(s.key_expr)))
        heard: list[str] = []
        user = "agents-0-1"
        with zenoh.open(client(ep, user, creds.passwords[user])) as s:
            subs = [s.declare_subscriber(key(RUN, "deliver", x),
                                         lambda smp: heard.append(str(smp.key_expr)))
                    for x in ("0-1", "2-3", 2)]
            time.sleep(0.3)
            for x in ("0-1", "2-3", 2):
                router.put(key(RUN, "deliver", x), b"d")
            for x in ("0-1", 0, 1, 2, "2-3", "0-3"):
                s.put(key(RUN, "report", x), b"r")
            time.sleep(0.5)
            for d in subs:
                d.undeclare()  # type: ignore[no-untyped-call]
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert sorted(got) == sorted(key(RUN, "report", x) for x in ("0-1", 0, 1))
    assert heard == [key(RUN, "deliver", "0-1")]


def test_packed_realtime_process_takes_its_block_bundle_and_reports_per_agent() -> None:
    """Under the real-time clock a packed process takes the channel's bundles on its own
    block's key (rt/deliver/<a>-<b>) and no other block's or agent's; it reports per agent
    (rt/report/<i>), never on a block key."""
    creds = Credentials.generate(RUN, [(0, 1), (2, 3)], realtime=True)
    ep = loopback(free_port())
    got: list[str] = []
    with creds.router(router_config(ep)) as cfg:
        router = zenoh.open(cfg)
    with router:
        sub = router.declare_subscriber(key(RUN, "rt", "report", "*"),
                                        lambda s: got.append(str(s.key_expr)))
        heard: list[str] = []
        user = "agents-0-1"
        with zenoh.open(client(ep, user, creds.passwords[user])) as s:
            subs = [s.declare_subscriber(key(RUN, "rt", "deliver", x),
                                         lambda smp: heard.append(str(smp.key_expr)))
                    for x in ("0-1", "2-3", 2, 1)]
            time.sleep(0.3)
            for x in ("0-1", "2-3", 2, 1):
                router.put(key(RUN, "rt", "deliver", x), b"d")
            for x in ("0-1", 0, 1, 2, "2-3"):
                s.put(key(RUN, "rt", "report", x), b"r")
            time.sleep(0.5)
            for d in subs:
                d.undeclare()  # type: ignore[no-untyped-call]
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert sorted(got) == sorted(key(RUN, "rt", "report", x) for x in (0, 1))
    assert sorted(heard) == sorted(key(RUN, "rt", "deliver", x) for x in ("0-1", 1))
