"""The toy bag datasets (Early et al. 2022, appendix D.1): toggle switch, push switch and dial.

Holds the oracles :class:`ToggleSwitchOracle`, :class:`PushSwitchOracle` and
:class:`DialOracle`, the bag generators :func:`toggle_switch_bags`,
:func:`push_switch_bags` and :func:`dial_bags`, and :class:`ToyBags` (what they return).

Every instance is 2-d: ``[switch, v]`` (toggle), ``[push, v]`` (push), ``[move, v]`` (dial).
Bags hold 10–20 instances (uniform, inclusive) and the bag label is the sum of the instance
rewards. Where the text of appendix D.1 and the data behind the paper's Table A6 (appendix D.3)
disagree, the defaults follow the data (the original generator) and the text's version is an
option (``spectator data generate --text-variant``):

- toggle: the observed switch flips with probability 0.2 per instance; the original ran
  one switch through all bags in turn (it starts on and is never reset), so a bag starts
  in whatever state the previous one ended (``carry_over=False`` starts every bag off).
  Reward ``switch · v``, ``v ~ U[0, 1)``. Return mean (std) in the original: 3.69 (2.12).
- push: a push (probability 0.2) flips the hidden switch *before* the reward; the switch
  starts off in each bag and pays ``v`` while **on** (``pays_when="off"``: the text's
  "v if ts = 0"). ``v ~ U[0, 1)``. Original: 3.35 (2.07).
- dial: with probability 0.2 the dial moves by ``m ~ U[−0.5, 0.5)``, before the reward;
  it starts at 0 and pays ``d + v`` (``reward="product"``: the text's ``d · v``),
  ``v ~ U[−0.5, 0.5)``. Original: 0.01 (4.79).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spectator.tasks.oracle import HiddenStateOracle

__all__ = [
    "DialOracle",
    "PushSwitchOracle",
    "ToggleSwitchOracle",
    "ToyBags",
    "dial_bags",
    "push_switch_bags",
    "toggle_switch_bags",
]

MIN_BAG, MAX_BAG, CHANGE_PROB = 10, 20, 0.2


@dataclass(frozen=True)
class ToyBags:
    """Zero-padded toy bags: ``observations (N, 20, 2)`` float32 and ``lengths (N,)``."""

    observations: NDArray[np.float32]
    lengths: NDArray[np.int64]


class ToggleSwitchOracle(HiddenStateOracle):
    """Toggle switch (Markovian): ``R = switch · v``; the "hidden" state copies the switch."""

    name: ClassVar[str] = "toggle_switch"
    obs_names: ClassVar[tuple[str, ...]] = ("switch", "value")
    hidden_names: ClassVar[tuple[str, ...]] = ("switch",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        switch, value = (float(v) for v in np.asarray(state, dtype=np.float64))
        return np.array([switch]), switch * value

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.asarray(states, dtype=np.float64)
        return s[:, :1].copy(), s[:, 0] * s[:, 1]


class PushSwitchOracle(HiddenStateOracle):
    """Push switch: a push flips the hidden switch, then ``R = v`` while it is on (or off)."""

    name: ClassVar[str] = "push_switch"
    obs_names: ClassVar[tuple[str, ...]] = ("push", "value")
    hidden_names: ClassVar[tuple[str, ...]] = ("switch",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)

    def __init__(self, pays_when: Literal["on", "off"] = "on") -> None:
        if pays_when not in ("on", "off"):
            raise ValueError(f"pays_when must be 'on' or 'off', got {pays_when!r}")
        self.pays_when = pays_when

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        push, value = (float(v) for v in np.asarray(state, dtype=np.float64))
        switch = float(np.asarray(hidden)[0])
        if push > 0.5:
            switch = 1.0 - switch
        paying = switch if self.pays_when == "on" else 1.0 - switch
        return np.array([switch]), paying * value

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.asarray(states, dtype=np.float64)
        h = np.asarray(hidden, dtype=np.float64)[:, 0]
        switch = np.where(s[:, 0] > 0.5, 1.0 - h, h)
        paying = switch if self.pays_when == "on" else 1.0 - switch
        return switch[:, None], paying * s[:, 1]


class DialOracle(HiddenStateOracle):
    """Dial: the dial moves by ``m`` first, then ``R = d + v`` (or ``d · v``)."""

    name: ClassVar[str] = "dial"
    obs_names: ClassVar[tuple[str, ...]] = ("move", "value")
    hidden_names: ClassVar[tuple[str, ...]] = ("dial",)
    # An unbounded random walk: the dial never resets within a bag.
    hidden_low: tuple[float, ...] = (-float("inf"),)
    hidden_high: tuple[float, ...] = (float("inf"),)

    def __init__(self, reward: Literal["sum", "product"] = "sum") -> None:
        if reward not in ("sum", "product"):
            raise ValueError(f"reward must be 'sum' or 'product', got {reward!r}")
        self.reward = reward

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        move, value = (float(v) for v in np.asarray(state, dtype=np.float64))
        dial = float(np.asarray(hidden)[0]) + move
        return np.array([dial]), dial + value if self.reward == "sum" else dial * value

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = np.asarray(states, dtype=np.float64)
        dial = np.asarray(hidden, dtype=np.float64)[:, 0] + s[:, 0]
        reward = dial + s[:, 1] if self.reward == "sum" else dial * s[:, 1]
        return dial[:, None], reward


def _lengths(rng: np.random.Generator, n_bags: int) -> NDArray[np.int64]:
    if n_bags < 1:
        raise ValueError(f"the number of bags must be positive, got {n_bags}")
    return rng.integers(MIN_BAG, MAX_BAG, endpoint=True, size=n_bags).astype(np.int64)


def _pack(
    first: NDArray[np.float64], value: NDArray[np.float64], lengths: NDArray[np.int64]
) -> ToyBags:
    mask = np.arange(MAX_BAG)[None, :] < lengths[:, None]
    obs = np.stack([np.where(mask, first, 0.0), np.where(mask, value, 0.0)], axis=-1)
    return ToyBags(observations=obs.astype(np.float32), lengths=lengths)


def toggle_switch_bags(
    n_bags: int,
    rng: np.random.Generator,
    *,
    flip_prob: float = CHANGE_PROB,
    carry_over: bool = True,
) -> ToyBags:
    """Toggle-switch bags: ``[switch, v]``, the switch flipping with ``flip_prob`` per instance."""
    lengths = _lengths(rng, n_bags)
    flips = rng.random((n_bags, MAX_BAG)) < flip_prob
    flips &= np.arange(MAX_BAG)[None, :] < lengths[:, None]
    flipped_in_bag = np.cumsum(flips, axis=1)  # (N, T): flips so far, the current one included
    if carry_over:
        # One switch runs through all bags: it starts on, and each bag starts where the last ended.
        before = np.concatenate([[0], np.cumsum(flipped_in_bag[:, -1])[:-1]])
        switch = (1 + before[:, None] + flipped_in_bag) % 2
    else:
        switch = flipped_in_bag % 2
    value = rng.random((n_bags, MAX_BAG))
    return _pack(switch.astype(np.float64), value, lengths)


def push_switch_bags(
    n_bags: int, rng: np.random.Generator, *, push_prob: float = CHANGE_PROB
) -> ToyBags:
    """Push-switch bags: ``[push, v]``, a push with probability ``push_prob`` per instance."""
    lengths = _lengths(rng, n_bags)
    push = (rng.random((n_bags, MAX_BAG)) < push_prob).astype(np.float64)
    value = rng.random((n_bags, MAX_BAG))
    return _pack(push, value, lengths)


def dial_bags(n_bags: int, rng: np.random.Generator, *, move_prob: float = CHANGE_PROB) -> ToyBags:
    """Dial bags: ``[move, v]``, the dial moving by ``U[−0.5, 0.5)`` with ``move_prob``."""
    lengths = _lengths(rng, n_bags)
    moves = rng.random((n_bags, MAX_BAG)) < move_prob
    move = np.where(moves, rng.random((n_bags, MAX_BAG)) - 0.5, 0.0)
    value = rng.random((n_bags, MAX_BAG)) - 0.5
    return _pack(move, value, lengths)
