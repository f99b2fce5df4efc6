"""Changed versions of the Key task, and agents that go places, for the retraining demo.

Holds :class:`ExtendedKeyOracle` (the map grew: a second treasure room at x ∈ [1.2, 1.4]
that, like the first, pays only with the key), :class:`MovedKeyOracle` (the treasure moved
to x ∈ [0.1, 0.3]; the old one pays nothing), :func:`agent_rollouts` (goal-directed agents
with exploration noise) and :func:`noisy_returns` (a rater's labels).

Both oracles subclass :class:`spectator.tasks.nav_oracles.KeyOracle` here, in training: the task
itself (``tasks/``) stays the paper's. The dynamics are the navigation task's (Early et al. 2022,
appendix E.1: move 0.1, Gaussian noise 0.02 per axis, 100 steps), in an arena
``[0, width] × [0, 1]``.

Why two changes (docs/guide/retraining.md): the base dataset covers the whole unit square, so
moving the treasure inside it *contradicts* base labels (half the Key bags reach the old
treasure with the key), and a model that learns the moved treasure must get worse on the
base test split: the gate refuses it, by design. A new room outside the old map changes
the oracle where the base data has nothing to say, so a model can learn it and stay as good
on the base data: the gate accepts it.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from spectator.tasks.nav_layout import KEY, SPAWN_BOXES, TREASURE, Rect
from spectator.tasks.nav_oracles import KeyOracle
from spectator.tasks.navigation import ACTION_VECTORS, EPISODE_STEPS, NOISE_STD, STEP_SIZE

__all__ = [
    "EXTENDED_WIDTH",
    "MOVED_TREASURE",
    "NEW_ROOM",
    "ExtendedKeyOracle",
    "MovedKeyOracle",
    "agent_rollouts",
    "noisy_returns",
]

EXTENDED_WIDTH = 1.5
NEW_ROOM = Rect(1.2, 0.7, 1.4, 0.9)
MOVED_TREASURE = Rect(0.1, 0.7, 0.3, 0.9)


class _TreasuresKeyOracle(KeyOracle):
    """Key with a set of treasure boxes: ``R = has_key · [s_t in any treasure]``."""

    treasures: ClassVar[tuple[Rect, ...]] = (TREASURE,)

    def _inside(self, states: NDArray[np.floating]) -> NDArray[np.bool_]:
        inside = np.zeros(np.asarray(states).shape[:-1], bool)
        for box in self.treasures:
            inside |= box.contains_batch(states)
        return inside

    def step(self, hidden: object, state: object) -> tuple[NDArray[np.float64], float]:
        h, r = self.step_batch(
            np.asarray(hidden, np.float64)[None], np.asarray(state, np.float64)[None]
        )
        return h[0], float(r[0])

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.where(KEY.contains_batch(states), 1.0, np.asarray(hidden, np.float64)[:, 0])
        reward = np.where(self._inside(states), h, 0.0)
        return h[:, None], reward


class ExtendedKeyOracle(_TreasuresKeyOracle):
    """The map grew to x ≤ 1.5 and a second treasure room (x ∈ [1.2, 1.4], y ∈ [0.7, 0.9])
    pays like the first, only with the key."""

    name: ClassVar[str] = "key_extended"
    treasures: ClassVar[tuple[Rect, ...]] = (TREASURE, NEW_ROOM)


class MovedKeyOracle(_TreasuresKeyOracle):
    """The treasure moved to x ∈ [0.1, 0.3], y ∈ [0.7, 0.9]; the old box pays nothing."""

    name: ClassVar[str] = "key_moved"
    treasures: ClassVar[tuple[Rect, ...]] = (MOVED_TREASURE,)


def _centre(box: Rect) -> tuple[float, float]:
    return (box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2


def agent_rollouts(
    n: int,
    rng: np.random.Generator,
    *,
    goals: tuple[Rect, ...],
    width: float = 1.0,
    steps: int = EPISODE_STEPS,
    explore: float = 0.25,
) -> NDArray[np.float32]:
    """``n`` trajectories ``(n, steps, 2)`` of agents that head for goals.

    Each agent starts in a spawn box and visits a plan of one to three waypoints: the key,
    one of ``goals`` or a random point, with the key first in half the plans. It takes the
    greedy action towards its waypoint (the larger axis first) with probability
    ``1 - explore``, else a random one, waits a few steps at each waypoint, and wanders once
    its plan is done. Dynamics: appendix E.1's, in ``[0, width] × [0, 1]``.
    """
    targets = [_centre(KEY), *(_centre(g) for g in goals)]
    plans = np.zeros((n, 3, 2))
    for i in range(n):
        k = int(rng.integers(1, 4))
        picks = [int(rng.integers(0, len(targets) + 1)) for _ in range(k)]
        if rng.random() < 0.5:
            picks[0] = 0
        for j in range(3):
            p = picks[min(j, k - 1)]
            plans[i, j] = (
                targets[p] if p < len(targets) else (rng.uniform(0, width), rng.uniform(0, 1))
            )
    stage = np.zeros(n, np.int64)
    wait = rng.integers(0, 12, size=n)
    pos = np.where(
        (rng.random(n) < 0.5)[:, None],
        SPAWN_BOXES[0].sample(rng, n),
        SPAWN_BOXES[1].sample(rng, n),
    )
    out = np.zeros((n, steps, 2), np.float32)
    rows = np.arange(n)
    for t in range(steps):
        out[:, t] = pos
        goal = plans[rows, np.minimum(stage, 2)]
        delta = goal - pos
        arrived = np.abs(delta).max(axis=1) < 0.05
        wait = np.where(arrived, wait - 1, wait)
        moving_on = arrived & (wait < 0)
        stage = np.where(moving_on, stage + 1, stage)
        wait = np.where(moving_on, rng.integers(0, 12, size=n), wait)
        horizontal = np.abs(delta[:, 0]) >= np.abs(delta[:, 1])
        greedy = np.where(
            horizontal,
            np.where(delta[:, 0] < 0, 1, 2),
            np.where(delta[:, 1] < 0, 3, 4),
        )
        greedy = np.where(arrived | (stage >= 3), 0, greedy)
        random_action = rng.integers(0, len(ACTION_VECTORS), size=n)
        wander = (rng.random(n) < explore) | (stage >= 3)
        action = np.where(wander, random_action, greedy)
        move = ACTION_VECTORS[action] * STEP_SIZE + rng.normal(0, NOISE_STD, (n, 2))
        pos = np.clip(pos + move, 0.0, [width, 1.0]).astype(np.float32)
    return out


def noisy_returns(
    returns: NDArray[np.float64], rng: np.random.Generator, *, std: float = 1.0, rel: float = 0.05
) -> NDArray[np.float64]:
    """A rater's labels: the true return plus Gaussian noise of std ``std + rel · |R|``."""
    r = np.asarray(returns, np.float64)
    return r + rng.normal(size=r.shape) * (std + rel * np.abs(r))
