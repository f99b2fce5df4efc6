"""The oracles of the 2D tasks Timer, Moving, Key and Charger (Early et al. 2022, appendix E.1).

Holds :class:`TimerOracle`, :class:`MovingOracle`, :class:`KeyOracle` and :class:`ChargerOracle`,
each a :class:`~spectator.tasks.oracle.HiddenStateOracle` over the state ``[x, y]``. Each
docstring quotes its appendix E.1 formula; ``step`` is the formula written out, ``step_batch``
the same in numpy.

Timing (the paper's footnote 6): the hidden state is updated from ``s_t`` first and the reward is
``R(s_t, h_{t+1})``. So Timer's hidden state is the 1-based step count: the step at index
t = 49 sees ``h = 50`` and still pays −1 in the treasure; t = 50 pays +1.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spectator.tasks.nav_layout import (
    CHARGE_ZONE_MAX_Y,
    KEY,
    MOVING_BOUNCE_TOLERANCE,
    MOVING_TREASURE_MAX_LEFT,
    MOVING_TREASURE_SPEED,
    MOVING_TREASURE_START,
    MOVING_TREASURE_WIDTH,
    TREASURE,
)
from spectator.tasks.navigation import EPISODE_STEPS
from spectator.tasks.oracle import HiddenStateOracle

__all__ = ["ChargerOracle", "KeyOracle", "MovingOracle", "TimerOracle"]

_XY = ("x", "y")


def _xy(state: ArrayLike) -> tuple[float, float]:
    s = np.asarray(state, dtype=np.float64)
    return float(s[0]), float(s[1])


class TimerOracle(HiddenStateOracle):
    """Timer: the treasure is poisoned for the first 50 steps.

    ``h_0 = 0``, ``h_{t+1} = h_t + 1``;
    ``R = in_treasure(s_t) · (−1 if h_{t+1} <= 50 else +1)``.

    Args:
        max_steps: the episode length, the bound declared for the step count.
    """

    name: ClassVar[str] = "timer"
    obs_names: ClassVar[tuple[str, ...]] = _XY
    hidden_names: ClassVar[tuple[str, ...]] = ("steps",)
    hidden_low: tuple[float, ...] = (0.0,)
    switch_step: ClassVar[int] = 50

    def __init__(self, max_steps: int = EPISODE_STEPS) -> None:
        # The count grows with the episode, so its bound is the episode length (100 steps).
        if max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {max_steps}")
        self.hidden_high = (float(max_steps),)

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        h = float(np.asarray(hidden)[0]) + 1.0
        x, y = _xy(state)
        reward = 0.0
        if TREASURE.contains(x, y):
            reward = -1.0 if h <= self.switch_step else 1.0
        return np.array([h]), reward

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.asarray(hidden, dtype=np.float64) + 1.0
        sign = np.where(h[:, 0] <= self.switch_step, -1.0, 1.0)
        reward = np.where(TREASURE.contains_batch(states), sign, 0.0)
        return h, reward


class MovingOracle(HiddenStateOracle):
    """Moving: the treasure's left edge oscillates between 0 and 0.8 at speed 0.02.

    ``h_0 = [0.4, −0.02]`` (left edge, velocity);
    ``h_{t+1} = [h⁰ + h¹, h¹ if 0 < h⁰ + h¹ < 0.8 else −h¹]`` (within 1e-4 of an edge
    counts as reaching it); ``R = 1 if h⁰_{t+1} <= x <= h⁰_{t+1} + 0.2 and 0.7 <= y <= 0.9``.
    """

    name: ClassVar[str] = "moving"
    obs_names: ClassVar[tuple[str, ...]] = _XY
    hidden_names: ClassVar[tuple[str, ...]] = ("treasure_left", "treasure_velocity")
    # A bounce flips the velocity once the edge is within the tolerance of 0 or 0.8, so the
    # edge never goes more than one step past either.
    hidden_low: tuple[float, ...] = (-MOVING_TREASURE_SPEED, -MOVING_TREASURE_SPEED)
    hidden_high: tuple[float, ...] = (
        MOVING_TREASURE_MAX_LEFT + MOVING_TREASURE_SPEED,
        MOVING_TREASURE_SPEED,
    )

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.array([MOVING_TREASURE_START, -MOVING_TREASURE_SPEED])

    @staticmethod
    def _bounces(left: float) -> bool:
        tol = MOVING_BOUNCE_TOLERANCE
        return not (tol < left < MOVING_TREASURE_MAX_LEFT - tol)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        h = np.asarray(hidden, dtype=np.float64)
        left = float(h[0]) + float(h[1])
        velocity = -float(h[1]) if self._bounces(left) else float(h[1])
        x, y = _xy(state)
        in_y = TREASURE.y0 <= y <= TREASURE.y1
        reward = 1.0 if in_y and left <= x <= left + MOVING_TREASURE_WIDTH else 0.0
        return np.array([left, velocity]), reward

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.asarray(hidden, dtype=np.float64)
        s = np.asarray(states, dtype=np.float64)
        left = h[:, 0] + h[:, 1]
        tol = MOVING_BOUNCE_TOLERANCE
        inside = (tol < left) & (left < MOVING_TREASURE_MAX_LEFT - tol)
        velocity = np.where(inside, h[:, 1], -h[:, 1])
        x, y = s[:, 0], s[:, 1]
        hit = (TREASURE.y0 <= y) & (y <= TREASURE.y1) & (left <= x)
        hit &= x <= left + MOVING_TREASURE_WIDTH
        return np.stack([left, velocity], axis=1), hit.astype(np.float64)


class KeyOracle(HiddenStateOracle):
    """Key: the treasure pays only once the key has been picked up.

    ``h_0 = 0``; ``h_{t+1} = 1 if s_t in the key box else h_t``;
    ``R = in_treasure(s_t) · h_{t+1}``.
    """

    name: ClassVar[str] = "key"
    obs_names: ClassVar[tuple[str, ...]] = _XY
    hidden_names: ClassVar[tuple[str, ...]] = ("has_key",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        x, y = _xy(state)
        h = 1.0 if KEY.contains(x, y) else float(np.asarray(hidden)[0])
        reward = h if TREASURE.contains(x, y) else 0.0
        return np.array([h]), reward

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.where(KEY.contains_batch(states), 1.0, np.asarray(hidden, dtype=np.float64)[:, 0])
        reward = np.where(TREASURE.contains_batch(states), h, 0.0)
        return h[:, None], reward


class ChargerOracle(HiddenStateOracle):
    """Charger: the treasure pays the charge banked in the zone ``y <= 0.3``.

    ``h_0 = 0``; ``h_{t+1} = min(h_t + 0.02, 1) if y_t <= 0.3 else h_t``;
    ``R = in_treasure(s_t) · h_{t+1}``.
    """

    name: ClassVar[str] = "charger"
    obs_names: ClassVar[tuple[str, ...]] = _XY
    hidden_names: ClassVar[tuple[str, ...]] = ("charge",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)
    charge_rate: ClassVar[float] = 0.02

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        x, y = _xy(state)
        h = float(np.asarray(hidden)[0])
        if y <= CHARGE_ZONE_MAX_Y:
            h = min(h + self.charge_rate, 1.0)
        reward = h if TREASURE.contains(x, y) else 0.0
        return np.array([h]), reward

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.asarray(hidden, dtype=np.float64)[:, 0]
        y = np.asarray(states, dtype=np.float64)[:, 1]
        h = np.where(y <= CHARGE_ZONE_MAX_Y, np.minimum(h + self.charge_rate, 1.0), h)
        reward = np.where(TREASURE.contains_batch(states), h, 0.0)
        return h[:, None], reward
