"""Every random stream of a run, as a child of the scenario's root seed (one place).

A stream is ``SeedSequence(seed, spawn_key=(word, ...))``. Agents' send schedules take
their own id as the first word (ids are below 2**32); the channel's streams take a word of
their own above every id, so no two streams ever share a key prefix:

- ``LOSS``: delivery loss of step k, ``(LOSS, k)``;
- ``DELAY``: real-time delivery delays of sender i's own step k, ``(DELAY, i, k)``;
- ``CRASH``: the crashes drawn for a random scenario, ``(CRASH,)``;
- ``BOOTSTRAP``: the resampled trial indices of a stress run's intervals, ``(BOOTSTRAP,)``
  of the run's root seed (rangeswarm.study.bootstrap).
"""

from __future__ import annotations

import numpy as np

LOSS = 2**32 + 1
CRASH = 2**32 + 2
DELAY = 2**32 + 3
BOOTSTRAP = 2**32 + 4
CHANNEL_STREAMS = {"loss": LOSS, "crash": CRASH, "delay": DELAY, "bootstrap": BOOTSTRAP}


def rng(seed: int, *spawn_key: int) -> np.random.Generator:
    """The generator of the stream ``spawn_key`` of the root seed ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=spawn_key))
