"""Custom send policies: `selftriggered` with a least gap (docs/results.md, "Send policies").

``least_4`` and ``least_5`` give an agent the gap of `selftriggered`, but never less than
4 or 5 steps (its first gap included). The margins of the longer gaps capture more
receivers (docs/policies.md, section 9.4), and the denser graph reaches consensus sooner.
On the stress trials (N = 8, 300 steps, 300 trials, seeds 1 to 3), `least_5` reached
consensus sooner than every fixed period and than `random:1-5`, in every trial, and spent
less than each of them but one (periodic:3-3 on seed 3: 167.8 against 166.5); it spends
more than `selftriggered`. Like every send policy they keep `safe` lossless (section
9.1). From this directory::

    swarm stress --agents 8 --trials 300 --steps 300 --seed 1 --schedule sync \
        --policies safe --param policy.send=selftriggered,sends:least_4,sends:least_5
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import rangeswarm as rs
from rangeswarm.model.laws import IntArray


def least_gap(least: int) -> Callable[[rs.SendInput], IntArray]:
    """`selftriggered`, with gaps of at least ``least`` (at most max_gap)."""
    floor = np.int64(least)

    def send(x: rs.SendInput) -> IntArray:
        gap = rs.SEND_POLICIES["selftriggered"].array(x)
        out: IntArray = np.maximum(gap, np.minimum(floor, x.max_gap))
        return out

    return send


least_4 = least_gap(4)
least_5 = least_gap(5)
