"""Shared helpers of the emulator tests."""

from __future__ import annotations

import numpy as np

from rangeswarm.runs.trace import Trace


def assert_traces_equal(emu: Trace, ref: Trace, steps: int | None = None) -> None:
    """Every array equal: floats to 1e-9 (NaN where NaN), bool/int exactly; ``steps``
    compares only the first completed steps of ``ref``."""
    s = emu.steps if steps is None else steps
    assert emu.steps == s
    for name, a in emu.arrays().items():
        b = ref.arrays()[name][: s + 1 if name == "positions" else s]
        assert a.shape == b.shape, name
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, equal_nan=True, err_msg=name)
        else:
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=name)
