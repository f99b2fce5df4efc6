"""Scripted probe paths (Early et al. 2022, appendix G, figures A2–A5) and the reward-map contexts.

Holds :func:`walk` (a noise-free path through waypoints, with waits), :data:`PROBES`
(task → named trajectories: optimal, too early / too late, failure cases) and
:data:`CONTEXTS` (task → named prefixes after which the predicted reward is mapped over
the plane). Positions follow the 2D simulator's 0.1 moves; Lunar Lander probes are built
from hand-set state vectors (position, zero velocity, legs in contact on the pad).

They are task knowledge (numpy only), shared by ``spectator probe`` (the PNGs of
:mod:`spectator.training.probing`) and the service's live probe for the page at ``/ui``
(:mod:`spectator.service.ui.probe`), which may not import the training package.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
from numpy.typing import NDArray

__all__ = ["CONTEXTS", "PROBES", "lunar_states", "walk"]

F32 = NDArray[np.float32]
Waypoint = tuple[float, float, int]  # x, y, steps to wait there after arriving


def walk(start: tuple[float, float], waypoints: list[Waypoint], total: int = 100) -> F32:
    """Positions (total, 2): axis-aligned 0.1 moves to each waypoint, then waits; the last
    position is held until ``total`` steps."""
    pos = np.array(start, dtype=np.float64)
    out = [pos.copy()]
    for x, y, wait in waypoints:
        for axis, goal in ((0, x), (1, y)):
            while abs(goal - pos[axis]) > 1e-9 and len(out) < total:
                pos[axis] += np.clip(goal - pos[axis], -0.1, 0.1)
                out.append(pos.copy())
        out += [pos.copy() for _ in range(wait)]
    while len(out) < total:
        out.append(pos.copy())
    return np.clip(np.array(out[:total]), 0.0, 1.0).astype(np.float32)


LEFT, RIGHT = (0.15, 0.5), (0.85, 0.5)
TREASURE, KEY, CHARGE = (0.5, 0.8), (0.5, 0.2), (0.15, 0.2)


def lunar_states(path: list[tuple[float, float, bool, int]]) -> F32:
    """8-d Lunar Lander states from (x, y, legs on ground, steps) segments, at rest."""
    rows = []
    for x, y, legs, steps in path:
        contact = 1.0 if legs else 0.0
        rows += [[x, y, 0.0, 0.0, 0.0, 0.0, contact, contact]] * steps
    return np.array(rows, dtype=np.float32)


def _descent(x: float, steps: int) -> list[tuple[float, float, bool, int]]:
    return [(x, 1.4 - 1.4 * (k + 1) / steps, False, 1) for k in range(steps - 1)]


PROBES: dict[str, dict[str, Callable[[], F32]]] = {
    "timer": {
        "optimal": lambda: walk(LEFT, [(0.5, 0.5, 0), (0.5, 0.6, 40), (*TREASURE, 0)]),
        "too early": lambda: walk(LEFT, [(*TREASURE, 0)]),
        "too late": lambda: walk(LEFT, [(0.5, 0.5, 70), (*TREASURE, 0)]),
        "challenging": lambda: walk(
            LEFT,
            [
                (0.5, 0.5, 38),
                (*TREASURE, 3),
                (0.5, 0.6, 3),
                (*TREASURE, 3),
                (0.5, 0.6, 2),
                (*TREASURE, 0),
            ],
        ),
    },
    "moving": {
        "static in range": lambda: walk(LEFT, [(0.5, 0.8, 0)]),
        "static left": lambda: walk(LEFT, [(0.2, 0.8, 0)]),
        "static right": lambda: walk(RIGHT, [(0.8, 0.8, 0)]),
        "never in": lambda: walk(LEFT, [(0.15, 0.2, 0)]),
    },
    "key": {
        "optimal left": lambda: walk(LEFT, [(*KEY, 0), (*TREASURE, 0)]),
        "optimal right": lambda: walk(RIGHT, [(*KEY, 0), (*TREASURE, 0)]),
        "suboptimal": lambda: walk(LEFT, [(*TREASURE, 3), (*KEY, 0), (*TREASURE, 0)]),
        "failure case": lambda: walk(LEFT, [(*TREASURE, 0)]),
    },
    "charger": {
        "charge 40 then treasure": lambda: walk(LEFT, [(*CHARGE, 40), (*TREASURE, 0)]),
        "charge 10 then treasure": lambda: walk(LEFT, [(*CHARGE, 10), (*TREASURE, 0)]),
        "no charge": lambda: walk(LEFT, [(*TREASURE, 0)]),
        "charge only": lambda: walk(LEFT, [(*CHARGE, 0)]),
    },
    "lunar_lander": {
        "correct": lambda: lunar_states(
            [*_descent(0.0, 40), (0.0, 0.0, True, 55), (0.0, 1.0, False, 405)]
        ),
        "no hover": lambda: lunar_states([*_descent(0.0, 40), (0.0, 0.0, True, 461)]),
        "too short": lambda: lunar_states(
            [*_descent(0.0, 40), (0.0, 0.0, True, 20), (0.6, 0.0, True, 441)]
        ),
        "never landed": lambda: lunar_states([*_descent(0.7, 40), (0.7, 0.4, False, 461)]),
    },
}

# Prefixes after which the next step's reward is mapped over the plane.
CONTEXTS: dict[str, dict[str, Callable[[], F32]]] = {
    "timer": {
        "t = 20": lambda: walk(LEFT, [], total=20),
        "t = 70": lambda: walk(LEFT, [], total=70),
    },
    "moving": {f"t = {t}": partial(walk, LEFT, [], total=t) for t in (5, 25, 45)},
    "key": {
        "without key": lambda: walk(LEFT, [], total=30),
        "with key": lambda: walk(LEFT, [(*KEY, 0), (0.5, 0.5, 0)], total=30),
    },
    "charger": {
        "no charge": lambda: walk(LEFT, [], total=45),
        "charged 10 steps": lambda: walk(LEFT, [(*CHARGE, 10), (0.15, 0.5, 0)], total=45),
        "charged 40 steps": lambda: walk(LEFT, [(*CHARGE, 40)], total=45),
    },
    "lunar_lander": {
        "before landing": lambda: lunar_states(_descent(0.0, 40)),
        "after 50 steps on the pad": lambda: lunar_states(
            [*_descent(0.0, 40), (0.0, 0.0, True, 55)]
        ),
    },
}
