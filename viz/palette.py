"""The colours, the legend rule and the time horizon shared by the figures (matplotlib),
the recording (Rerun) and the CLI, so that an agent has the same colour in all of them,
from 2 to 1000 agents.

Up to 10 agents: matplotlib's tab10. More: a continuous colour map (evenly spaced samples
of ``CMAP``'s darker part, readable on a white and a dark background), since any
qualitative palette repeats. Per-agent legends and labels stop above ``FEW`` agents; the
team's aggregates (total, median, envelope) take their place. Importing this module is
cheap (numpy only; matplotlib loads only for more than 10 agents).
"""

from __future__ import annotations

import numpy as np

FEW = 8  # up to this many agents: a legend entry and a label per agent
MARGIN = 0.25  # figures' time axes end at the consensus step times 1 + MARGIN,
MIN_TAIL = 10  # and at least MIN_TAIL steps after it
CMAP = "turbo"
CMAP_SPAN = (0.05, 0.9)  # turbo's ends: dark blue to red, without the pale yellow-green
# matplotlib's tab10
PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
], dtype=np.uint8)
# the team's own lines: mid-luminance, so that they show in a light and a dark theme
TEAM_COLOR = (230, 40, 200)     # magenta: the team (total, median)
FIXED_COLOR = (110, 110, 110)   # mid grey: the fixed-initial-range baseline
SPREAD_COLOR = (0, 140, 130)    # teal: the spread
TOLERANCE_COLOR = (230, 120, 0)  # orange: the consensus tolerance
GRID_COLOR = (128, 128, 128, 110)


def agent_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB colours, one per agent: tab10 up to 10 agents, else ``CMAP``."""
    if n <= len(PALETTE):
        return PALETTE[np.arange(n)]
    from matplotlib import colormaps

    lut = colormaps[CMAP](np.linspace(0.0, 1.0, 256))[:, :3]  # interpolated between its
    at = np.linspace(*CMAP_SPAN, n) * 255.0  # 256 entries: no two neighbours alike
    rgb = np.stack([np.interp(at, np.arange(256), lut[:, c]) for c in range(3)], axis=1)
    out: np.ndarray = np.round(rgb * 255.0).astype(np.uint8)
    return out


def unit(rgb: tuple[int, ...] | np.ndarray) -> tuple[float, ...]:
    """A 0..255 colour as matplotlib's 0..1 floats."""
    return tuple(float(c) / 255.0 for c in rgb)
