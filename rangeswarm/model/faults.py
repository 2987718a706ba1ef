"""Channel faults that both engines reproduce from the seed (docs/semantics.md §6).

- Delivery loss: each delivery i -> j of step k is dropped independently with probability
  ``loss``, decided by the channel's own stream ``(streams.LOSS, k)``. A dropped
  delivery is neither received nor acknowledged; the sender still pays.
- Crashes: agent i is down during steps [step, restart) (forever without restart): it
  neither transmits, receives nor moves. On restart it has lost its memory: no held
  messages, its next range is its initial range; its schedule goes on as if nothing
  happened (it transmits at its first scheduled step >= restart). With a send policy it
  transmits first at ``resumed_send``: the step its last transmission announced (its
  ``next_k``, which the restarted agent is told) or the restart step if that has passed.
- Latency with jitter (the real-time clock only): each delivery i -> j of i's own step k is
  held by the channel for ``latency + jitter * U`` model seconds (the unit of T; wall
  seconds = that / speed), U uniform in [0, 1) from the stream ``(streams.DELAY, i, k)``
  (one draw per receiver j, indexed by j). The real-time clock's loss is the lockstep law
  itself, keyed by (own step k, i, j) only, so a seed drops the same deliveries whatever the
  order in which reports arrive.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model import streams
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray


def dropped_deliveries(seed: int, k: int, n: int, loss: float) -> BoolArray:
    """Which deliveries of step k the channel drops: (N, N) bool, [sender, receiver]."""
    if loss <= 0.0:
        return np.zeros((n, n), dtype=np.bool_)
    out: BoolArray = streams.rng(seed, streams.LOSS, k).random((n, n)) < loss
    return out


def alive_table(n: int, steps: int, crashes: tuple[tuple[int, int, int | None], ...]) -> BoolArray:
    """alive[k, i] for k in 0..K-1 from (agent, step, restart or None) triples."""
    alive = np.ones((steps, n), dtype=np.bool_)
    for agent, step, restart in crashes:
        alive[step : steps if restart is None else restart, agent] = False
    return alive


def resumed_send(restart: int | IntArray, announced: int | IntArray) -> IntArray:
    """The first transmission of an agent that restarts at step ``restart`` under a send
    policy (docs/semantics.md §6): the ``next_k`` its last transmission announced before
    the crash (its own table's first step if it had not transmitted yet), or the restart
    step if that has passed. Never earlier: a message it sent before the crash stays valid
    until that ``next_k``, and one value per sender (docs/policies.md, F6) needs its next
    message to come no sooner."""
    out: IntArray = np.maximum(restart, announced)
    return out


def delivery_delays(seed: int, sender: int, k: int, n: int, latency: float,
                    jitter: float) -> FloatArray:
    """Model-time delay (s) of each delivery of ``sender``'s own-step-k transmission: (N,)
    indexed by receiver, each in [latency, latency + jitter)."""
    if jitter <= 0.0:
        return np.full(n, latency)
    out: FloatArray = latency + jitter * streams.rng(seed, streams.DELAY, sender, k).random(n)
    return out
