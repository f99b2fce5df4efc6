"""The Lunar Lander oracle: land on the pad for 50 steps, then take off and hover.

Holds :class:`LunarLanderOracle`, its reward terms :func:`r_pad`, :func:`r_no_contact`,
:func:`r_hover` and :func:`r_shaping` (scalar) with :func:`reward_terms_batch` computing
all four for B states at once, and the zone tests :func:`on_pad` / :func:`in_hover_zone`
(and their ``_batch`` forms), with the constants :data:`PAD_STEPS`,
:data:`PAD_HALF_WIDTH`, :data:`HOVER_X`, :data:`HOVER_Y`. The state is gymnasium's 8-vector
``[x, y, vx, vy, angle, angular_velocity, left_contact, right_contact]``
(:data:`LUNAR_OBS_NAMES`); the environment is in :mod:`spectator.tasks.lunar_lander_env`.

The oracle of Early et al. 2022 (appendix E.1), with the pad counter ``h`` (``h_0 = 0``)
updated first (footnote 6)::

    h_{t+1} = min(h_t + 1, 50) if R_pad(s_t) = 1 else h_t
    R = R_pad(s_t) + R_shaping(s_t, 0)                       if h_{t+1} < 50
        R_no_contact(s_t) + R_hover(s_t) + R_shaping(s_t, 1)  otherwise

So the 50th step on the pad is already paid by the second phase.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spectator.tasks.oracle import HiddenStateOracle

__all__ = [
    "HOVER_X",
    "HOVER_Y",
    "LUNAR_OBS_NAMES",
    "PAD_HALF_WIDTH",
    "PAD_STEPS",
    "LunarLanderOracle",
    "in_hover_zone",
    "in_hover_zone_batch",
    "on_pad",
    "on_pad_batch",
    "r_hover",
    "r_no_contact",
    "r_pad",
    "r_shaping",
    "reward_terms_batch",
]

LUNAR_OBS_NAMES: tuple[str, ...] = (
    "x",
    "y",
    "vx",
    "vy",
    "angle",
    "angular_velocity",
    "left_contact",
    "right_contact",
)
PAD_STEPS = 50
PAD_HALF_WIDTH = 0.2  # gymnasium's helipad spans x ∈ [-0.2, 0.2] in observation units
HOVER_X = (-0.5, 0.5)
HOVER_Y = (0.75, 1.25)


def _f(state: ArrayLike) -> tuple[float, ...]:
    s = np.asarray(state, dtype=np.float64)
    if s.shape != (8,):
        raise ValueError(
            f"expected a Lunar Lander state of length 8, got shape {s.shape}: "
            f"[{', '.join(LUNAR_OBS_NAMES)}]"
        )
    return tuple(float(v) for v in s)


def on_pad(state: ArrayLike) -> bool:
    """Both legs touch the ground and ``-0.2 <= x <= 0.2`` (contacts read as ``> 0.5``)."""
    x, *_, cl, cr = _f(state)
    return -PAD_HALF_WIDTH <= x <= PAD_HALF_WIDTH and cl > 0.5 and cr > 0.5


def in_hover_zone(state: ArrayLike) -> bool:
    """``-0.5 <= x <= 0.5`` and ``0.75 <= y <= 1.25``."""
    x, y, *_ = _f(state)
    return HOVER_X[0] <= x <= HOVER_X[1] and HOVER_Y[0] <= y <= HOVER_Y[1]


def r_pad(state: ArrayLike) -> float:
    """R_pad: 1 when on the pad (:func:`on_pad`), else 0."""
    return 1.0 if on_pad(state) else 0.0


def r_no_contact(state: ArrayLike) -> float:
    """R_no_contact: 1 when neither leg touches the ground, else 0."""
    *_, cl, cr = _f(state)
    return 1.0 if cl <= 0.5 and cr <= 0.5 else 0.0


def r_hover(state: ArrayLike) -> float:
    """R_hover: 1 inside the hover zone above the pad (:func:`in_hover_zone`), else 0."""
    return 1.0 if in_hover_zone(state) else 0.0


def r_shaping(state: ArrayLike, y_target: float) -> float:
    """R_shaping: ``0.1 · max(2 − (‖(x, y − y_target)‖ + ‖(vx, vy)‖ + |θ| + |θ̇|), 0)``."""
    x, y, vx, vy, angle, spin, *_ = _f(state)
    cost = math.hypot(x, y - y_target) + math.hypot(vx, vy) + abs(angle) + abs(spin)
    return 0.1 * max(2.0 - cost, 0.0)


def on_pad_batch(states: NDArray[np.floating]) -> NDArray[np.bool_]:
    """:func:`on_pad` for states ``(B, 8)``, shape ``(B,)``."""
    s = np.asarray(states, dtype=np.float64)
    x = s[:, 0]
    inside: NDArray[np.bool_] = (-PAD_HALF_WIDTH <= x) & (x <= PAD_HALF_WIDTH)
    return inside & (s[:, 6] > 0.5) & (s[:, 7] > 0.5)


def in_hover_zone_batch(states: NDArray[np.floating]) -> NDArray[np.bool_]:
    """:func:`in_hover_zone` for states ``(B, 8)``, shape ``(B,)``."""
    s = np.asarray(states, dtype=np.float64)
    x, y = s[:, 0], s[:, 1]
    inside: NDArray[np.bool_] = (HOVER_X[0] <= x) & (x <= HOVER_X[1])
    return inside & (HOVER_Y[0] <= y) & (y <= HOVER_Y[1])


def reward_terms_batch(states: NDArray[np.floating]) -> dict[str, NDArray[np.float64]]:
    """All reward terms for states ``(B, 8)``: ``pad``, ``no_contact``, ``hover``,
    ``shaping_0`` and ``shaping_1`` (``R_shaping`` with ``y_target`` 0 and 1), each ``(B,)``."""
    s = np.asarray(states, dtype=np.float64)
    x, y, vx, vy, angle, spin, cl, cr = (s[:, i] for i in range(8))
    left, right = cl > 0.5, cr > 0.5
    pad = on_pad_batch(s)
    hover = in_hover_zone_batch(s)
    speed, tilt = np.hypot(vx, vy), np.abs(angle)

    def shaping(y_target: float) -> NDArray[np.float64]:
        cost = np.hypot(x, y - y_target) + speed + tilt + np.abs(spin)
        return np.asarray(0.1 * np.maximum(2.0 - cost, 0.0), dtype=np.float64)

    return {
        "pad": pad.astype(np.float64),
        "no_contact": (~left & ~right).astype(np.float64),
        "hover": hover.astype(np.float64),
        "shaping_0": shaping(0.0),
        "shaping_1": shaping(1.0),
    }


class LunarLanderOracle(HiddenStateOracle):
    """Rewards landing on the pad for 50 steps, then taking off to hover above it.

    The hidden state is the pad counter, capped at 50 (see the module docstring).
    """

    name: ClassVar[str] = "lunar_lander"
    obs_names: ClassVar[tuple[str, ...]] = LUNAR_OBS_NAMES
    hidden_names: ClassVar[tuple[str, ...]] = ("pad_steps",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (float(PAD_STEPS),)

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        h = float(np.asarray(hidden)[0])
        if on_pad(state):
            h = min(h + 1.0, float(PAD_STEPS))
        if h < PAD_STEPS:
            reward = r_pad(state) + r_shaping(state, 0.0)
        else:
            reward = r_no_contact(state) + r_hover(state) + r_shaping(state, 1.0)
        return np.array([h]), reward

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        terms = reward_terms_batch(states)
        h = np.asarray(hidden, dtype=np.float64)[:, 0]
        h = np.where(terms["pad"] > 0, np.minimum(h + 1.0, float(PAD_STEPS)), h)
        landing = terms["pad"] + terms["shaping_0"]
        hovering = terms["no_contact"] + terms["hover"] + terms["shaping_1"]
        return h[:, None], np.where(h < PAD_STEPS, landing, hovering)
