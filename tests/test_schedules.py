"""Send schedules: periodic, explicit and seeded random."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rangeswarm.model.schedules import NO_NEXT, At, Every, Random, schedule_table, send_steps


def test_every_with_offset_includes_first_step_beyond_horizon() -> None:
    assert send_steps(Every(3, 1), 0, 0, 10).tolist() == [1, 4, 7, 10]
    assert send_steps(Every(1, 0), 0, 0, 3).tolist() == [0, 1, 2, 3]


def test_at_keeps_first_beyond_and_ends() -> None:
    assert send_steps(At((0, 5, 12, 20)), 0, 0, 10).tolist() == [0, 5, 12]
    assert send_steps(At((2, 3)), 0, 0, 10).tolist() == [2, 3]


@given(st.integers(1, 5), st.integers(0, 4), st.integers(0, 10**6), st.integers(0, 20),
       st.integers(1, 200))
def test_random_intervals_stay_in_bounds_and_reproduce(
    low: int, extra: int, seed: int, agent: int, horizon: int
) -> None:
    spec = Random(low, low + extra, offset=0)
    steps = send_steps(spec, seed, agent, horizon)
    again = send_steps(spec, seed, agent, horizon)
    assert np.array_equal(steps, again)
    gaps = np.diff(steps)
    assert np.all((gaps >= low) & (gaps <= low + extra))
    assert steps[-1] >= horizon and (steps.size == 1 or steps[-2] < horizon)


def test_random_streams_differ_between_agents_and_seeds() -> None:
    a = send_steps(Random(1, 9), 1, 0, 500)
    assert not np.array_equal(a, send_steps(Random(1, 9), 1, 1, 500))
    assert not np.array_equal(a, send_steps(Random(1, 9), 2, 0, 500))


def test_schedule_table_next_k() -> None:
    sent, nxt = schedule_table([Every(2), At((1, 4))], 0, 6)
    assert sent[:, 0].tolist() == [True, False, True, False, True, False]
    assert nxt[0, 0] == 2 and nxt[4, 0] == 6
    assert sent[:, 1].tolist() == [False, True, False, False, True, False]
    assert nxt[1, 1] == 4 and nxt[4, 1] == NO_NEXT


def test_explicit_steps_must_increase() -> None:
    # the TOML loader says so with the key's name; a schedule built in Python says so too
    # (an unordered list would give negative deltas to the range policies)
    with pytest.raises(ValueError, match="strictly increasing"):
        At((3, 1))
    with pytest.raises(ValueError, match="non-negative"):
        At((-1, 2))
