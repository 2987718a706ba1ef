"""Hostile input during a lockstep run: a fuzzer process (no credentials, no keys) floods
the report keys with garbage and well-formed but wrong reports; the channel rejects and
counts each kind, and the honest agents' trace still equals the simulator's. The router
has no access control here (``auth=False``) so that the fuzzer can connect: with message
tags every one of its messages is ``forged``; without them (``--insecure``) the schema and
the channel's checks name each kind."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import msgpack
import pytest
from emu_helpers import assert_traces_equal

from rangeswarm.channel import emulate
from rangeswarm.channel.emulator import free_port
from rangeswarm.engine.sim import simulate
from rangeswarm.net.bridge import loopback
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.messages import Report, WireError, decode_report

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
FUZZER = Path(__file__).with_name("fuzz_reports.py")


@pytest.mark.parametrize("macs", [False, True], ids=["insecure", "tagged"])
@pytest.mark.parametrize("per_process", [1, 3], ids=["per-agent", "bundled"])
def test_fuzzer_is_rejected_counted_and_harmless(per_process: int, macs: bool,
                                                 tmp_path: Path) -> None:
    """One agent per process (per-agent reports), or three (bundles: the fuzzer then sends
    bad bundles on the block keys too)."""
    scenario = replace(random_scenario(5 if per_process == 1 else 7, seed=31,
                                       schedule="random:1-3", policy="lemma", steps=300))
    port, run = free_port(), "rtesthostile"
    fuzzer = subprocess.Popen([sys.executable, str(FUZZER), loopback(port), run,
                               str(scenario.n), "5", "60", str(per_process)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        trace = emulate(scenario, tmp_path / "run", port=port, run=run,
                        agents_per_process=per_process, auth=False, macs=macs)
        out, err = fuzzer.communicate(timeout=30)
    finally:
        fuzzer.kill()
        fuzzer.wait()
    assert fuzzer.returncode == 0, err
    assert int(out) > 0
    assert_traces_equal(trace, simulate(scenario))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed"
    rejected = summary["rejected"]
    kinds = ["garbage", "wrong_type", "non_finite", "bad_id", "impersonation", "too_far"]
    kinds += ["duplicate"] if per_process > 1 else []
    if macs:  # every message with a valid key is refused for its tag, before parsing
        kinds = ["bad_id", "forged"]
        assert set(rejected) <= {"bad_id", "forged", "unexpected_bundle", "unexpected_report"}, \
            rejected
    for kind in kinds:
        assert rejected.get(kind, 0) > 0, (kind, rejected)
    if per_process > 1:  # blocks 0-2 and 3-5 bundled, agent 6 alone
        assert summary["taken"] == {"bundle": 2 * 301, "report": 301}
    assert summary["malformed_reports"] >= sum(rejected.values()) - rejected.get("off_truth", 0)


@pytest.mark.parametrize(("payload", "kind"), [
    (b"\xc1 not msgpack", "garbage"),
    (msgpack.packb([1, 2]), "garbage"),
    (msgpack.packb({"t": "nope"}), "garbage"),
    (msgpack.packb({"t": "report", "i": "zero", "k": 0, "r": [0.0, 0.0]}), "wrong_type"),
    (msgpack.packb({"t": "report", "i": 0, "k": 0, "r": [float("nan"), 0.0]}), "non_finite"),
    (msgpack.packb({"t": "report", "i": 9, "k": 0, "r": [0.0, 0.0]}), "bad_id"),
    (msgpack.packb({"t": "report", "i": 0, "k": 0, "r": [0.0, 0.0], "f": 5}), "wrong_type"),
    (msgpack.packb({"t": "report", "i": 0, "k": 0, "r": [0.0, 0.0], "f": {"x": -1}}),
     "invalid"),
])
def test_wire_errors_are_classified(payload: bytes, kind: str) -> None:
    with pytest.raises(WireError) as err:
        decode_report(payload, 4)
    assert err.value.kind == kind


def test_refusal_counts_travel_in_final_reports() -> None:
    r = Report(1, 3, (0.5, 1.0), (0.0, 0.1), refused=(("forged", 2), ("garbage", 1)))
    assert decode_report(r.to_wire(), 4).refused == (("forged", 2), ("garbage", 1))
    assert "f" not in msgpack.unpackb(Report(1, 3, (0.5, 1.0), (0.0, 0.1)).to_wire())
