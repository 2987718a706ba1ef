"""A custom range policy for the example notebook (examples/study.ipynb).

``padded`` plans the paper's Lemma range with a 10 % safety margin on the motion term:
``d = farthest acked distance + 1.1 * delta * (||u|| + gamma) * T``. It is a pure function
of the PlanInput rows, like the built-in policies, so the simulator and the agent
processes compute the same ranges. Use it as ``margin:padded`` from this directory.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model.laws import FloatArray, norm2
from rangeswarm.model.policies import PlanInput


def padded(plan: PlanInput) -> FloatArray:
    motion = plan.delta * (norm2(plan.control) + plan.gamma) * plan.T
    out: FloatArray = plan.farthest + 1.1 * motion
    return np.asarray(out, dtype=np.float64)
