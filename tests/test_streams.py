"""Every random stream of a run has its own key under the root seed (rangeswarm.model.streams)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rangeswarm.model import streams
from rangeswarm.model.checks import MAX_INT

ROOT = Path(__file__).resolve().parent.parent


def test_channel_streams_differ_and_lie_above_every_agent_id() -> None:
    words = list(streams.CHANNEL_STREAMS.values())
    assert len(set(words)) == len(words), streams.CHANNEL_STREAMS
    # an agent's schedule stream is (agent id,): a team lists its agents one by one, so
    # ids stay far below 2**32, and every channel word lies above
    assert min(words) >= 2**32 and max(words) < MAX_INT


def test_streams_are_seeded_children_of_the_root_seed() -> None:
    a = streams.rng(7, streams.LOSS, 3).random(4)
    assert np.array_equal(a, streams.rng(7, streams.LOSS, 3).random(4))
    assert not np.array_equal(a, streams.rng(8, streams.LOSS, 3).random(4))
    assert not np.array_equal(a, streams.rng(7, streams.DELAY, 3).random(4))


def test_no_stream_is_drawn_outside_the_streams_module() -> None:
    """spawn_key appears in one place: a new stream must take a word there."""
    core = [p for p in (ROOT / "rangeswarm").rglob("*.py") if p.name != "streams.py"]
    others = [p for d in ("agents", "channel", "viz", "cli") for p in (ROOT / d).rglob("*.py")]
    bad = [str(p.relative_to(ROOT)) for p in core + others
           if re.search(r"spawn_key\s*=", p.read_text())]
    assert not bad, bad
