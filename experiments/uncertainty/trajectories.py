"""The trajectories the uncertainty study scores beyond the test split.

Holds :func:`goal_directed_episodes` (a scripted, noisy greedy policy in
:class:`~spectator.tasks.navigation.NavigationEnv` that goes for the task's reward, as an RL
agent's late episodes do), :func:`visit_histogram`, :func:`rarest_cells` and
:func:`stay_in_cells` (trajectories that stay where the random-policy training bags went
least), and :data:`GOAL_TASKS`, the tasks the scripted policy knows.

Every trajectory is 100 states ``s_0 … s_99`` in [0, 1]², the states an episode's oracle
scores (the last state an episode reaches is not scored), as in the datasets.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from spectator.tasks.nav_layout import (
    CHARGE_ZONE_MAX_Y,
    KEY,
    MOVING_TREASURE_WIDTH,
    TREASURE,
    Rect,
)
from spectator.tasks.navigation import (
    ACTION_NAMES,
    EPISODE_STEPS,
    NOISE_STD,
    NavigationEnv,
    nav_transition,
)
from spectator.tasks.registry import make_oracle

__all__ = [
    "GOAL_TASKS",
    "cell_bounds",
    "goal_directed_episodes",
    "greedy_action",
    "rarest_cells",
    "stay_in_cells",
    "visit_histogram",
]

NOOP, LEFT, RIGHT, DOWN, UP = range(len(ACTION_NAMES))
#: Within this distance of its target on both axes the policy stays put (no-op).
ARRIVED = 0.05
#: Timer: where the policy waits, just below the treasure, before it may enter.
TIMER_WAIT = (0.5, 0.58)
#: Timer: the first step index at which the policy heads into the treasure (two steps from
#: the waiting point; the treasure pays +1 from index 50 on).
TIMER_GO = 48
#: Charger: where the policy charges (the middle of the zone's width, below y = 0.3).
CHARGE_POINT = (0.5, CHARGE_ZONE_MAX_Y / 2)


def _centre(box: Rect) -> tuple[float, float]:
    return (box.x0 + box.x1) / 2.0, (box.y0 + box.y1) / 2.0


def greedy_action(position: NDArray[np.floating], target: tuple[float, float]) -> int:
    """The action that moves toward ``target`` along the axis farther from it; no-op once
    within :data:`ARRIVED` of it on both axes."""
    dx = target[0] - float(position[0])
    dy = target[1] - float(position[1])
    if max(abs(dx), abs(dy)) < ARRIVED:
        return NOOP
    if abs(dx) >= abs(dy):
        return RIGHT if dx > 0 else LEFT
    return UP if dy > 0 else DOWN


#: A task's target: (step index t, hidden state after s_t, this episode's charge goal) → (x, y).
Target = Callable[[int, NDArray[np.float64], float], tuple[float, float]]


def _key_target(t: int, hidden: NDArray[np.float64], goal: float) -> tuple[float, float]:
    return _centre(TREASURE) if hidden[0] >= 1.0 else _centre(KEY)


def _charger_target(t: int, hidden: NDArray[np.float64], goal: float) -> tuple[float, float]:
    return _centre(TREASURE) if hidden[0] >= goal else CHARGE_POINT


def _timer_target(t: int, hidden: NDArray[np.float64], goal: float) -> tuple[float, float]:
    return _centre(TREASURE) if t >= TIMER_GO else TIMER_WAIT


def _moving_target(t: int, hidden: NDArray[np.float64], goal: float) -> tuple[float, float]:
    # hidden = (left edge, velocity) after s_t; the next state is paid against the next edge.
    left = float(hidden[0] + hidden[1])
    return left + MOVING_TREASURE_WIDTH / 2.0, _centre(TREASURE)[1]


_TARGETS: dict[str, Target] = {
    "key": _key_target,
    "charger": _charger_target,
    "timer": _timer_target,
    "moving": _moving_target,
}
#: The tasks :func:`goal_directed_episodes` has a policy for, and what each does.
GOAL_TASKS: dict[str, str] = {
    "key": "to the key, then to the treasure, and stays",
    "charger": "to the charge zone (y ≤ 0.3) until a charge drawn per episode from "
    "U(0.4, 1) is banked, then to the treasure, and stays",
    "timer": "to just below the treasure, waits, enters at step 48 and stays",
    "moving": "follows the moving treasure's centre",
}


def goal_directed_episodes(
    task: str,
    n: int,
    rng: np.random.Generator,
    *,
    epsilon: float = 0.1,
    steps: int = EPISODE_STEPS,
) -> NDArray[np.float32]:
    """``n`` episodes ``(n, steps, 2)`` of a noisy greedy policy in ``NavigationEnv``.

    At each step the policy reads the state and the oracle's hidden state (as the paper's
    oracle agent does) and moves toward the task's target (:data:`GOAL_TASKS`); with
    probability ``epsilon`` it takes a uniformly random action instead. The environment
    adds its own motion noise and clips to [0, 1]².
    """
    if task not in _TARGETS:
        raise ValueError(f"no goal-directed policy for {task!r}: choose one of {sorted(_TARGETS)}")
    target = _TARGETS[task]
    oracle = make_oracle(task)
    env = NavigationEnv(max_steps=steps)
    out = np.empty((n, steps, 2), dtype=np.float32)
    for i in range(n):
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        hidden = oracle.initial_hidden()
        goal = float(rng.uniform(0.4, 1.0))
        for t in range(steps):
            out[i, t] = obs
            hidden, _ = oracle.step(hidden, obs)
            if t == steps - 1:
                break
            if rng.random() < epsilon:
                action = int(rng.integers(len(ACTION_NAMES)))
            else:
                action = greedy_action(obs, target(t, hidden, goal))
            obs, *_ = env.step(action)
    return out


def visit_histogram(positions: NDArray[np.floating], bins: int = 20) -> NDArray[np.int64]:
    """Visits per cell of a ``bins`` × ``bins`` grid over [0, 1]² (``[i, j]``: x-cell i,
    y-cell j; the upper edge 1 falls in the last cell)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    counts, _, _ = np.histogram2d(p[:, 0], p[:, 1], bins=bins, range=[[0.0, 1.0], [0.0, 1.0]])
    return counts.astype(np.int64)


def rarest_cells(histogram: NDArray[np.integer], n: int) -> list[tuple[int, int]]:
    """The ``n`` least-visited cells ``(i, j)``, fewest first (ties in row-major order)."""
    flat = np.asarray(histogram).ravel()
    order = np.argsort(flat, kind="stable")[:n]
    width = histogram.shape[1]
    return [(int(k // width), int(k % width)) for k in order]


def cell_bounds(cell: tuple[int, int], bins: int) -> Rect:
    """The square of cell ``(i, j)`` of a ``bins`` × ``bins`` grid over [0, 1]²."""
    w = 1.0 / bins
    return Rect(cell[0] * w, cell[1] * w, (cell[0] + 1) * w, (cell[1] + 1) * w)


def stay_in_cells(
    cells: Sequence[tuple[int, int]],
    n: int,
    rng: np.random.Generator,
    *,
    bins: int = 20,
    steps: int = EPISODE_STEPS,
    noise_std: float = NOISE_STD,
) -> NDArray[np.float32]:
    """``n`` trajectories ``(n, steps, 2)``, each starting uniformly inside one of ``cells``
    (taken in turn) and staying near it: :func:`greedy_action` toward the cell's centre (a
    no-op within :data:`ARRIVED` of it, so a step never overshoots by more than that), with
    the environment's motion noise, clipped to [0, 1]² (the environment's own transition)."""
    if not cells:
        raise ValueError("stay_in_cells needs at least one cell")
    boxes = [cell_bounds(cells[k % len(cells)], bins) for k in range(n)]
    lo = np.array([[b.x0, b.y0] for b in boxes])
    hi = np.array([[b.x1, b.y1] for b in boxes])
    centre = (lo + hi) / 2.0
    out = np.empty((n, steps, 2), dtype=np.float32)
    out[:, 0] = rng.uniform(lo, hi).astype(np.float32)
    for t in range(1, steps):
        p = out[:, t - 1].astype(np.float64)
        d = centre - p
        along_x = np.abs(d[:, 0]) >= np.abs(d[:, 1])
        toward = np.where(
            along_x, np.where(d[:, 0] > 0, RIGHT, LEFT), np.where(d[:, 1] > 0, UP, DOWN)
        )
        action = np.where(np.abs(d).max(axis=1) < ARRIVED, NOOP, toward)
        out[:, t] = nav_transition(p, action, rng.normal(0.0, noise_std, (n, 2)))
    return out
