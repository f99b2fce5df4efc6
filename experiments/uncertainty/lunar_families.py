"""Lunar Lander's trajectories for the uncertainty study beyond its test split.

The training bags are flown by the scripted pilots of
:mod:`spectator.training.datasets.lunar_controller`; the families here are not:

- :func:`random_action_episodes`: a uniformly random continuous action every step (no
  pilot), which no scripted flight does (its throttle follows :func:`track_point`);
- :func:`hold_cell_episodes`: a pilot that holds the centre of one of the position-grid
  cells the training bags visited least, for the whole episode (:func:`position_histogram`,
  :func:`holdable_cells`, :func:`rarest_holdable_cells`).

Each episode is flown through the environment :func:`fly_episode` uses
(:func:`~spectator.tasks.lunar_lander_env.make_lunar_lander_env`) and ends as it does: at
the 500-step limit, or when the lander leaves ``|x| <= 1`` (the off-screen state that ends
it is not kept). A family is a list of ``(L, 8)`` float32 arrays, one per episode, ``L``
at most 500 and varying.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from spectator.tasks.lunar_lander_env import LUNAR_EPISODE_STEPS, make_lunar_lander_env
from spectator.training.datasets.lunar_controller import HOVER_SAG, track_point

__all__ = [
    "GROUND_CEILING",
    "HOLD_NOISE",
    "PositionGrid",
    "fly",
    "hold_cell_episodes",
    "holdable_cells",
    "position_histogram",
    "random_action_episodes",
    "rarest_holdable_cells",
]


def _ground_ceiling() -> float:
    # gymnasium's LunarLander draws the terrain's chunk heights from U(0, H/2) (then averages
    # neighbours, which cannot exceed H/2) and puts the pad at H/4, where H is the viewport's
    # height in world units; the observation's y is (body y − (H/4 + LEG_DOWN/SCALE)) / (H/2),
    # and a lander standing on ground of height g has its body about LEG_DOWN/SCALE above g
    # (y ≈ 0 on the pad). So no ground is ever higher than y = (H/2 − H/4) / (H/2).
    from gymnasium.envs.box2d.lunar_lander import SCALE, VIEWPORT_H

    height = VIEWPORT_H / SCALE
    return (height / 2 - height / 4) / (height / 2)


#: The highest a lander standing on the ground can read in observation ``y``, over every
#: terrain gymnasium draws (0.5): above it the lander is airborne in every episode.
GROUND_CEILING: float = _ground_ceiling()
#: The hold pilot's default throttle noise (standard deviation added to both engines; the
#: training pilots draw theirs per episode from [0, 0.3]).
HOLD_NOISE = 0.05

#: A policy: (state, step index) → action ``[main, side]``.
Policy = Callable[[NDArray[np.float32], int], NDArray[np.float32]]


def fly(env: gym.Env[Any, Any], policy: Policy, seed: int) -> NDArray[np.float32]:
    """The states ``(L, 8)`` of one episode of ``policy``, as :func:`fly_episode` keeps them:
    ``s_0`` … the last state an action was taken from, until the 500-step limit or the
    episode's end (off screen)."""
    state, _ = env.reset(seed=seed)
    states = np.zeros((LUNAR_EPISODE_STEPS, 8), dtype=np.float32)
    n = 0
    while n < LUNAR_EPISODE_STEPS:
        states[n] = state
        action = policy(state, n)
        n += 1
        state, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return states[:n]


def random_action_episodes(n: int, rng: np.random.Generator) -> list[NDArray[np.float32]]:
    """``n`` episodes whose every action is drawn uniformly from ``[−1, 1]²`` (main, side)."""

    def policy(state: NDArray[np.float32], t: int) -> NDArray[np.float32]:
        return rng.uniform(-1.0, 1.0, 2).astype(np.float32)

    env = make_lunar_lander_env()
    try:
        return [fly(env, policy, int(rng.integers(2**31 - 1))) for _ in range(n)]
    finally:
        env.close()


# -- the position grid ------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionGrid:
    """A ``bins`` × ``bins`` grid over ``x_range`` × ``y_range`` (observation units); cell
    ``(i, j)`` is x-cell ``i``, y-cell ``j``."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    bins: int

    @property
    def cell_size(self) -> tuple[float, float]:
        return (
            (self.x_range[1] - self.x_range[0]) / self.bins,
            (self.y_range[1] - self.y_range[0]) / self.bins,
        )

    def bounds(self, cell: tuple[int, int]) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)`` of ``cell``."""
        w, h = self.cell_size
        x0, y0 = self.x_range[0] + cell[0] * w, self.y_range[0] + cell[1] * h
        return x0, y0, x0 + w, y0 + h

    def centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bounds(cell)
        return (x0 + x1) / 2.0, (y0 + y1) / 2.0

    def histogram(self, positions: NDArray[np.floating]) -> NDArray[np.int64]:
        """Visits per cell of ``positions`` ``(…, 2)``; ``[i, j]`` as the cells (the upper
        edges fall in the last cells; positions outside the ranges are not counted)."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        counts, _, _ = np.histogram2d(
            p[:, 0], p[:, 1], bins=self.bins, range=[list(self.x_range), list(self.y_range)]
        )
        return counts.astype(np.int64)

    def contains(self, cell: tuple[int, int], positions: NDArray[np.floating]) -> NDArray[np.bool_]:
        """Which of ``positions`` ``(n, 2)`` lie in ``cell`` (lower edges in, upper out)."""
        x0, y0, x1, y1 = self.bounds(cell)
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        return (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)

    def visits_at(
        self, histogram: NDArray[np.integer], positions: NDArray[np.floating]
    ) -> NDArray[np.int64]:
        """``histogram``'s count of the cell each of ``positions`` ``(n, 2)`` lies in (as
        :meth:`histogram` bins it); 0 outside the grid, where no training step was either."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        w, h = self.cell_size
        i = np.floor((p[:, 0] - self.x_range[0]) / w).astype(np.int64)
        j = np.floor((p[:, 1] - self.y_range[0]) / h).astype(np.int64)
        inside = (p[:, 0] >= self.x_range[0]) & (p[:, 0] <= self.x_range[1])
        inside &= (p[:, 1] >= self.y_range[0]) & (p[:, 1] <= self.y_range[1])
        i, j = np.clip(i, 0, self.bins - 1), np.clip(j, 0, self.bins - 1)  # upper edges
        counts = np.asarray(histogram, dtype=np.int64)[i, j]
        return np.where(inside, counts, 0)

    def as_dict(self) -> dict[str, Any]:
        return {"x_range": list(self.x_range), "y_range": list(self.y_range), "bins": self.bins}


def position_histogram(
    positions: NDArray[np.floating], bins: int = 20
) -> tuple[PositionGrid, NDArray[np.int64]]:
    """The grid over the range ``positions`` ``(…, 2)`` cover (their min to max of x and of
    y) and its visit counts."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        raise ValueError("position_histogram needs at least one position")
    lo, hi = p.min(axis=0), p.max(axis=0)
    if np.any(hi <= lo):
        raise ValueError(f"the positions span no area: x {lo[0]}..{hi[0]}, y {lo[1]}..{hi[1]}")
    grid = PositionGrid((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])), bins)
    return grid, grid.histogram(p)


def holdable_cells(grid: PositionGrid, floor: float = GROUND_CEILING) -> NDArray[np.bool_]:
    """``(bins, bins)``: the cells a lander can hold in every episode, those whose lower
    edge is at or above ``floor`` (by default :data:`GROUND_CEILING`, the highest the
    ground can be anywhere). Lower cells are under the ground in some terrains (beside the
    pad) or under the pad (below y = 0)."""
    h = grid.cell_size[1]
    lower = grid.y_range[0] + np.arange(grid.bins) * h
    # the same lower edges as bounds() computes, with a tolerance for the float sums
    row = lower >= floor - 1e-9 * max(abs(floor), 1.0)
    return np.broadcast_to(row[None, :], (grid.bins, grid.bins)).copy()


def rarest_holdable_cells(
    histogram: NDArray[np.integer], holdable: NDArray[np.bool_], n: int
) -> list[tuple[int, int]]:
    """The ``n`` least-visited cells ``(i, j)`` among the ``holdable`` ones, fewest first
    (ties in row-major order, as :func:`~experiments.uncertainty.trajectories.rarest_cells`)."""
    counts = np.asarray(histogram)
    if counts.shape != holdable.shape:
        raise ValueError(f"histogram {counts.shape} and mask {holdable.shape} differ in shape")
    candidates = np.flatnonzero(holdable.ravel())
    if len(candidates) < n:
        raise ValueError(f"asked for {n} cells, but only {len(candidates)} can be held")
    order = candidates[np.argsort(counts.ravel()[candidates], kind="stable")][:n]
    width = counts.shape[1]
    return [(int(k // width), int(k % width)) for k in order]


def hold_cell_episodes(
    grid: PositionGrid,
    cells: Sequence[tuple[int, int]],
    n: int,
    rng: np.random.Generator,
    *,
    noise_std: float = HOLD_NOISE,
) -> list[NDArray[np.float32]]:
    """``n`` episodes, episode ``k`` holding the centre of ``cells[k % len(cells)]``.

    Every step the pilot flies :func:`track_point` towards the centre, with the target's
    height raised by :data:`HOVER_SAG` so that the hovering lander settles at the centre
    rather than that far below it, plus Gaussian throttle noise of ``noise_std`` on both
    engines, clipped to ``[−1, 1]``. The lander starts where every episode does (top
    centre), so each episode begins with the flight to its cell.
    """
    if not cells:
        raise ValueError("hold_cell_episodes needs at least one cell")
    env = make_lunar_lander_env()
    out = []
    try:
        for k in range(n):
            x, y = grid.centre(cells[k % len(cells)])

            def policy(
                state: NDArray[np.float32], t: int, x: float = x, y: float = y + HOVER_SAG
            ) -> NDArray[np.float32]:
                main, side = track_point(state, x, y)
                if noise_std > 0:
                    main += float(rng.normal(0.0, noise_std))
                    side += float(rng.normal(0.0, noise_std))
                action = np.array([main, side], dtype=np.float32)
                return np.clip(action, np.float32(-1.0), np.float32(1.0))

            out.append(fly(env, policy, int(rng.integers(2**31 - 1))))
    finally:
        env.close()
    return out
