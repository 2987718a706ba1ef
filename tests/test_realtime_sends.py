"""A send policy on real processes under the real-time clock (docs/policies.md, section
9.1): every transmission the agents decide is judged at the own step announced before it,
its gap in [1, max_gap]; summary.json counts the trace's transmissions; no edge is lost
that the real-time model does not explain; the recording's instants are the trace's.

What timing decides (lateness, consensus) is not asserted: the checks hold at any load.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_viz_instants import check_instants

from rangeswarm.channel.emulator import emulate
from rangeswarm.engine.rtworld import RtWorld
from rangeswarm.spec.scenario import load
from rangeswarm.wire.realtime import RtReport

pytestmark = pytest.mark.integration


@pytest.mark.timeout(300)
def test_a_self_triggered_team_on_real_processes(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    s = replace(load("paper"), steps=100, policy="safe_rt", send_policy="selftriggered",
                max_gap=6)
    # the reports as they reach the channel's judge (this process): next_k is on the wire,
    # not in the trace
    reports: dict[tuple[int, int], RtReport] = {}
    judge = RtWorld.on_report

    def spy(world: RtWorld, rep: RtReport, *args: Any, **kw: Any) -> Any:
        reports.setdefault((rep.agent, rep.k), rep)
        return judge(world, rep, *args, **kw)

    monkeypatch.setattr(RtWorld, "on_report", spy)
    out = tmp_path / "run"
    trace = emulate(s, out, clock="realtime", speed=10.0,
                    observer=["--record", str(out / "session.rrd")])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == 100
    assert summary["agent_exit_codes"] == [0] * 4
    K, sent = s.steps, trace.sent
    told = {(i, k): rep for (i, k), rep in reports.items() if k < K and rep.range is not None}
    assert set(told) == set(zip(*np.nonzero(sent.T), strict=True))  # each one judged once
    for i in range(s.n):
        steps = np.flatnonzero(sent[:, i])
        assert steps[0] == 0  # the table's first transmission (every step from 0)
        for k, after in zip(steps, [*steps[1:], None], strict=True):
            nxt = told[(i, int(k))].next_k
            assert 1 <= nxt - k <= s.max_gap, (i, k, nxt)
            if nxt < K:  # transmitted exactly then, unless that report never arrived
                missing = (i, nxt) not in reports
                assert after == nxt or missing, (i, k, nxt, after)
            else:
                assert after is None
    assert summary["send_policy"] == "selftriggered"
    assert summary["transmissions"] == int(sent.sum()) < sent.size  # gaps were chosen
    assert summary["transmissions_per_agent"] == sent.sum(axis=0).tolist()
    model = summary["realtime_model"]
    assert model["lost_edges"]["law"] == 0 and model["lost_without_violation"] == 0
    assert sum(model["lost_edges"].values()) == summary["lost_edges"] == int(trace.lost.sum())
    assert summary["recording"] == {"complete": True, "recorder_exit": 0,
                                    "recorded_steps": 100}
    check_instants(out / "session.rrd", trace)
