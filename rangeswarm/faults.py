"""Channel faults that both engines reproduce from the seed (docs/semantics.md §6).

- Delivery loss: each delivery i -> j of step k is dropped independently with probability
  ``loss``, decided by the channel's own stream ``SeedSequence(seed, spawn_key=(LOSS_STREAM,
  k))``. A dropped delivery is neither received nor acknowledged; the sender still pays.
- Crashes: agent i is down during steps [step, restart) (forever without restart): it
  neither transmits, receives nor moves. On restart it has lost its memory: no held
  messages, its next range is its initial range; its schedule goes on as if nothing
  happened (it transmits at its first scheduled step >= restart).
"""

from __future__ import annotations

import numpy as np

from rangeswarm.laws import BoolArray

LOSS_STREAM = 2**32 + 1  # spawn-key word of the loss stream; agents use (agent id,)


def dropped_deliveries(seed: int, k: int, n: int, loss: float) -> BoolArray:
    """Which deliveries of step k the channel drops: (N, N) bool, [sender, receiver]."""
    if loss <= 0.0:
        return np.zeros((n, n), dtype=np.bool_)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LOSS_STREAM, k)))
    out: BoolArray = rng.random((n, n)) < loss
    return out


def alive_table(n: int, steps: int, crashes: tuple[tuple[int, int, int | None], ...]) -> BoolArray:
    """alive[k, i] for k in 0..K-1 from (agent, step, restart or None) triples."""
    alive = np.ones((steps, n), dtype=np.bool_)
    for agent, step, restart in crashes:
        alive[step : steps if restart is None else restart, agent] = False
    return alive
