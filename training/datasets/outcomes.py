"""Outcome classes and their caps, for class-balanced datasets (Early et al. 2022, appendix E.2).

Holds :class:`OutcomeSpace` (the axes of a task's classes, their per-class cap fractions
``p_k`` and the classifier ``C_k``), :data:`OUTCOME_SPACES` (one per task),
:func:`get_outcome_space` and :func:`accept_under_caps`, the generate-and-select rule.

A trajectory is kept only while fewer than ``ceil(p_k · N)`` of the kept ones share its class
(appendix E.2 with N = 5000 gives Timer 10 per cell, Moving 250 per count,
Key 1250 / 1250 / 2500, Charger 10 per cell; Lunar Lander 0.2 · N per class).

Definitions where appendix E.2 leaves room (all written from the appendix's text):

- Timer: ``num_neg`` / ``num_pos`` count the steps paid −1 / +1 (0..50 each).
- Moving: ``num_treasure`` counts the steps paid 1 (0..100).
- Key: ``treasure`` if any step is paid (the treasure reached with the key), else
  ``key_no_treasure`` if the key was picked up, else ``no_key``.
- Charger: ``num_treasure`` counts steps in the treasure (0..100); ``charge_bin`` bins the
  mean charge over those steps as ``min(floor(20 m), 19)``, shown 1-based as in appendix E.2
  (0.0 → 1, 0.48 → 10, 0.96 → 20); a trajectory that never enters the treasure is bin 1.
- Lunar Lander: ``pad_bin`` is 0, 1–49 or 50+ steps on the pad (uncapped count);
  ``take_off`` is whether, after first reaching the pad, the lander is ever airborne
  (both legs off the ground) above y = 0.2 (the original code's test, so that a bounce is
  not a take-off); ``hover_bin`` is 0, 1–19 or 20+ steps in the hover zone counted from the
  step the pad count reaches 50, or, when it never does, from the first step on the pad
  (the paper's footnote 7). 9 of the 18 cells are realisable.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spectator.tasks.lunar_lander import PAD_STEPS, in_hover_zone_batch, on_pad_batch
from spectator.tasks.nav_layout import TREASURE
from spectator.tasks.oracle import OracleTrace

__all__ = ["OUTCOME_SPACES", "OutcomeSpace", "accept_under_caps", "get_outcome_space"]

# classifier(states (B, T, D), trace, valid (B, T)) -> per-axis class indices, each (B,)
Classifier = Callable[
    [NDArray[np.float32], OracleTrace, NDArray[np.bool_]], tuple[NDArray[np.int64], ...]
]


@dataclass(frozen=True)
class OutcomeSpace:
    """The outcome classes of one task: a grid of axes, flattened in C order.

    Attributes:
        axes: the name of each axis.
        labels: the label of each value along each axis.
        cap_fractions: ``p_k`` per flat class.
        classifier: maps a batch of trajectories to per-axis indices.
    """

    axes: tuple[str, ...]
    labels: tuple[tuple[str, ...], ...]
    cap_fractions: tuple[float, ...]
    classifier: Classifier

    @property
    def shape(self) -> tuple[int, ...]:
        """The number of values along each axis."""
        return tuple(len(lab) for lab in self.labels)

    @property
    def n_classes(self) -> int:
        """The number of flat classes (cells of the grid)."""
        return math.prod(self.shape)

    def caps(self, n_bags: int) -> NDArray[np.int64]:
        """``ceil(p_k · n_bags)`` per class (rounded first, so 0.002 · 5000 is exactly 10)."""
        return np.array([math.ceil(round(p * n_bags, 9)) for p in self.cap_fractions])

    def classify(
        self, states: NDArray[np.float32], trace: OracleTrace, lengths: NDArray[np.int64]
    ) -> NDArray[np.int64]:
        """The flat class of each trajectory of a padded batch ``(B, T, D)``."""
        valid = np.arange(states.shape[1])[None, :] < np.asarray(lengths)[:, None]
        indices = self.classifier(states, trace, valid)
        flat: NDArray[np.int64] = np.ravel_multi_index(indices, self.shape).astype(np.int64)
        return flat

    def label(self, flat: int) -> str:
        """A readable name for a flat class, e.g. ``num_neg=3, num_pos=10``."""
        if len(self.axes) == 1 and self.axes[0] == "class":
            return self.labels[0][flat]
        index = np.unravel_index(flat, self.shape)
        return ", ".join(
            f"{a}={lab[i]}" for a, lab, i in zip(self.axes, self.labels, index, strict=True)
        )


def accept_under_caps(
    classes: NDArray[np.int64], counts: NDArray[np.int64], caps: NDArray[np.int64], room: int
) -> NDArray[np.int64]:
    """Indices of ``classes`` kept by generate-and-select, in order; updates ``counts``.

    Exactly the sequential rule of appendix E.2 (keep a trajectory while its class is under its cap,
    stop after ``room`` kept) applied to the batch in order, but vectorised.
    """
    order = np.argsort(classes, kind="stable")
    sorted_classes = classes[order]
    first = np.searchsorted(sorted_classes, sorted_classes, side="left")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(classes)) - first  # position among earlier same-class items
    kept = np.flatnonzero(rank < (caps - counts)[classes])[:room]
    np.add.at(counts, classes[kept], 1)
    return kept


def _count(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    counts: NDArray[np.int64] = mask.sum(axis=1).astype(np.int64)
    return counts


def _timer(
    s: NDArray[np.float32], tr: OracleTrace, v: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    return _count((tr.rewards < 0) & v), _count((tr.rewards > 0) & v)


def _moving(
    s: NDArray[np.float32], tr: OracleTrace, v: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    return (_count((tr.rewards > 0) & v),)


def _key(
    s: NDArray[np.float32], tr: OracleTrace, v: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    has_key = ((tr.hidden[..., 0] > 0.5) & v).any(axis=1)
    treasure = ((tr.rewards > 0) & v).any(axis=1)
    return (np.where(treasure, 2, np.where(has_key, 1, 0)).astype(np.int64),)


def _charger(
    s: NDArray[np.float32], tr: OracleTrace, v: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    inside = TREASURE.contains_batch(s) & v
    n = _count(inside)
    mean_charge = (tr.hidden[..., 0] * inside).sum(axis=1) / np.maximum(n, 1)
    # The 1e-9 keeps a mean of exactly 0.05·k (say 0.04 and 0.06) out of the bin below it.
    charge_bin = np.minimum(np.floor(20.0 * mean_charge + 1e-9), 19).astype(np.int64)
    return n, charge_bin


def _lunar(
    s: NDArray[np.float32], tr: OracleTrace, v: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    b, t = s.shape[:2]
    flat = s.reshape(b * t, -1)
    pad = on_pad_batch(flat).reshape(b, t) & v
    hover = in_hover_zone_batch(flat).reshape(b, t) & v
    pad_so_far = np.cumsum(pad, axis=1)
    total = pad_so_far[:, -1]
    airborne = (s[..., 6] <= 0.5) & (s[..., 7] <= 0.5) & (s[..., 1] > 0.2) & v
    take_off = np.asarray((airborne & (pad_so_far >= 1)).any(axis=1), dtype=np.int64)
    since = np.where(total >= PAD_STEPS, PAD_STEPS, 1)
    hover_steps = _count(hover & (pad_so_far >= since[:, None]))
    pad_bin: NDArray[np.int64] = np.digitize(total, [1, PAD_STEPS]).astype(np.int64)
    hover_bin: NDArray[np.int64] = np.digitize(hover_steps, [1, 20]).astype(np.int64)
    return pad_bin, take_off, hover_bin


def _range(n: int) -> tuple[str, ...]:
    return tuple(str(i) for i in range(n))


OUTCOME_SPACES: dict[str, OutcomeSpace] = {
    "timer": OutcomeSpace(
        ("num_neg", "num_pos"), (_range(51), _range(51)), (0.002,) * 2601, _timer
    ),
    "moving": OutcomeSpace(("num_treasure",), (_range(101),), (0.05,) * 101, _moving),
    "key": OutcomeSpace(
        ("class",), (("no_key", "key_no_treasure", "treasure"),), (0.25, 0.25, 0.5), _key
    ),
    "charger": OutcomeSpace(
        ("num_treasure", "charge_bin"),
        (_range(101), tuple(str(i + 1) for i in range(20))),
        (0.002,) * 2020,
        _charger,
    ),
    "lunar_lander": OutcomeSpace(
        ("pad_bin", "take_off", "hover_bin"),
        (("0", "1-49", "50+"), ("no", "yes"), ("0", "1-19", "20+")),
        (0.2,) * 18,
        _lunar,
    ),
}


def get_outcome_space(task: str) -> OutcomeSpace:
    """The outcome space of a class-balanced task; raises ``ValueError`` for the others."""
    try:
        return OUTCOME_SPACES[task]
    except KeyError:
        known = ", ".join(OUTCOME_SPACES)
        raise ValueError(
            f"task {task!r} has no outcome classes (balanced tasks: {known})"
        ) from None
