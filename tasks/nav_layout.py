"""2D navigation geometry (Early et al. 2022, appendix E.1): boxes and zones in [0, 1]².

Holds :class:`Rect` (an axis-aligned box with inclusive bounds) and the layout shared by the
Timer, Moving, Key and Charger tasks: :data:`SPAWN_BOXES`, :data:`TREASURE`, :data:`KEY`,
:data:`CHARGE_ZONE_MAX_Y`, and the Moving treasure's constants (:data:`MOVING_TREASURE_START`,
:data:`MOVING_TREASURE_SPEED`, :data:`MOVING_TREASURE_WIDTH`, :data:`MOVING_TREASURE_MAX_LEFT`,
:data:`MOVING_BOUNCE_TOLERANCE`).

Box tests are inclusive (``x0 <= x <= x1``), as appendix E.1 writes them, and always compare
in float64 so that a float32 observation and its float64 copy fall on the same side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CHARGE_ZONE_MAX_Y",
    "KEY",
    "MOVING_BOUNCE_TOLERANCE",
    "MOVING_TREASURE_MAX_LEFT",
    "MOVING_TREASURE_SPEED",
    "MOVING_TREASURE_START",
    "MOVING_TREASURE_WIDTH",
    "SPAWN_BOXES",
    "TREASURE",
    "Rect",
]


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle ``[x0, x1] × [y0, y1]`` with inclusive edges."""

    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        if not (self.x0 <= self.x1 and self.y0 <= self.y1):
            raise ValueError(f"empty rectangle: {self}")

    def contains(self, x: float, y: float) -> bool:
        """Whether the point ``(x, y)`` lies in the box, edges included."""
        x, y = float(x), float(y)
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1

    def contains_batch(self, xy: NDArray[np.floating]) -> NDArray[np.bool_]:
        """:meth:`contains` for points ``(..., 2)``; returns a bool array of shape ``(...)``."""
        p = np.asarray(xy, dtype=np.float64)
        x, y = p[..., 0], p[..., 1]
        inside: NDArray[np.bool_] = (
            (self.x0 <= x) & (x <= self.x1) & (self.y0 <= y) & (y <= self.y1)
        )
        return inside

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` points drawn uniformly from the box, shape ``(n, 2)``."""
        return np.stack([rng.uniform(self.x0, self.x1, n), rng.uniform(self.y0, self.y1, n)], -1)


# The agent starts in one of two boxes, each with probability ½.
SPAWN_BOXES: tuple[Rect, Rect] = (Rect(0.1, 0.4, 0.2, 0.6), Rect(0.8, 0.4, 0.9, 0.6))

# Timer, Key and Charger (appendix E.1): in_treasure([x, y]) = 1 if 0.4 <= x <= 0.6 and
# 0.7 <= y <= 0.9.
TREASURE = Rect(0.4, 0.7, 0.6, 0.9)

# Key (appendix E.1): the key is picked up when 0.4 <= x <= 0.6 and 0.1 <= y <= 0.3.
KEY = Rect(0.4, 0.1, 0.6, 0.3)

# Charger (appendix E.1): the charge grows while y <= 0.3, at any x.
CHARGE_ZONE_MAX_Y = 0.3

# Moving (appendix E.1): h_0 = [0.4, -0.02]; the treasure is 0.2 wide and its left edge stays
# in [0, 0.8].
MOVING_TREASURE_START = 0.4
MOVING_TREASURE_SPEED = 0.02
MOVING_TREASURE_WIDTH = 0.2
MOVING_TREASURE_MAX_LEFT = 0.8
# Summing 0.02 steps in floating point lands a hair either side of an edge (0.4 - 20 × 0.02
# gives -6e-17, and 40 steps back up give 0.8000000000000004); a hair inside would delay
# the bounce by a step, so bounce within this distance of an edge (as the original code did).
MOVING_BOUNCE_TOLERANCE = 1e-4
