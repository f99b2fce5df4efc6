"""The rewardless 2D navigation environment shared by Timer, Moving, Key and Charger.

Holds :class:`NavigationEnv` (a ``gymnasium.Env``), the pure transition
:func:`nav_transition` it steps with, :func:`sample_spawn`, the action table
:data:`ACTION_VECTORS` (0 no-op, 1 left, 2 right, 3 down, 4 up) and the constants
:data:`STEP_SIZE`, :data:`NOISE_STD`, :data:`EPISODE_STEPS`.

Dynamics (Early et al. 2022, appendix E.1): an action moves the agent 0.1 in its direction;
the motion vector is then corrupted by zero-mean Gaussian noise (std 0.02 per axis) and the
position clipped into [0, 1]². The noise is added to every action's motion vector, the no-op's
zero vector included (appendix E.1 adds it after choosing the motion, for all five actions).
Episodes last 100 steps and then truncate. Positions are kept as float32 values, so the
observation the agent sees is exactly the state the oracle scores.

The environment pays no reward: wrap it in :class:`~spectator.tasks.oracle_reward.OracleReward`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.tasks.nav_layout import SPAWN_BOXES

__all__ = [
    "ACTION_NAMES",
    "ACTION_VECTORS",
    "EPISODE_STEPS",
    "NOISE_STD",
    "STEP_SIZE",
    "NavigationEnv",
    "nav_transition",
    "sample_spawn",
]

ACTION_NAMES: tuple[str, ...] = ("no-op", "left", "right", "down", "up")
ACTION_VECTORS: NDArray[np.float64] = np.array(
    [[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]]
)
STEP_SIZE = 0.1
NOISE_STD = 0.02
EPISODE_STEPS = 100


def nav_transition(
    position: NDArray[np.floating],
    action: NDArray[np.integer] | int,
    noise: NDArray[np.floating],
    step_size: float = STEP_SIZE,
) -> NDArray[np.float32]:
    """The position after one step: ``clip(p + step_size · a + noise, 0, 1)`` as float32.

    Works on one agent (``position (2,)``, ``action ()``, ``noise (2,)``) or on B at once
    (``(B, 2)``, ``(B,)``, ``(B, 2)``); the environment and batch rollouts share it.
    """
    move = ACTION_VECTORS[np.asarray(action)] * step_size + np.asarray(noise, dtype=np.float64)
    new: NDArray[np.float32] = np.clip(
        np.asarray(position, dtype=np.float64) + move, 0.0, 1.0
    ).astype(np.float32)
    return new


def sample_spawn(rng: np.random.Generator, n: int) -> NDArray[np.float32]:
    """``n`` start positions ``(n, 2)``: a spawn box with probability ½ each, uniform inside."""
    left = SPAWN_BOXES[0].sample(rng, n)
    right = SPAWN_BOXES[1].sample(rng, n)
    pick_right = rng.random(n) < 0.5
    return np.where(pick_right[:, None], right, left).astype(np.float32)


class NavigationEnv(gym.Env[NDArray[np.float32], np.int64]):
    """Rewardless point navigation in the unit square, 5 discrete actions, 100 steps.

    Observations are ``[x, y]`` in ``Box(0, 1, (2,), float32)``; the reward is always 0;
    the episode never terminates and truncates after ``max_steps`` steps.

    Example:
        >>> from spectator.tasks import NavigationEnv, OracleReward, TimerOracle
        >>> env = OracleReward(NavigationEnv(), TimerOracle(), append_hidden=True)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape
        (3,)
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        *,
        max_steps: int = EPISODE_STEPS,
        step_size: float = STEP_SIZE,
        noise_std: float = NOISE_STD,
    ) -> None:
        if max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {max_steps}")
        if noise_std < 0:
            raise ValueError(f"noise_std must be non-negative, got {noise_std}")
        self.max_steps = max_steps
        self.step_size = step_size
        self.noise_std = noise_std
        self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(len(ACTION_NAMES))
        self._position = np.zeros(2, dtype=np.float32)
        self._t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Starts an episode in a random spawn box; ``options={"position": [x, y]}`` overrides."""
        super().reset(seed=seed)
        if options is not None and "position" in options:
            start = np.asarray(options["position"], dtype=np.float32)
            if start.shape != (2,) or not self.observation_space.contains(start):
                raise ValueError(f"options['position'] must be [x, y] in [0, 1]², got {start!r}")
            self._position = start
        else:
            self._position = sample_spawn(self.np_random, 1)[0]
        self._t = 0
        return self._position.copy(), {}

    def step(
        self, action: np.int64 | int
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(
                f"invalid action {action!r}: expected an integer in 0..4 "
                f"({', '.join(f'{i} {n}' for i, n in enumerate(ACTION_NAMES))})"
            )
        noise = self.np_random.normal(0.0, self.noise_std, size=2)
        self._position = nav_transition(self._position, int(action), noise, self.step_size)
        self._t += 1
        truncated = self._t >= self.max_steps
        return self._position.copy(), 0.0, False, truncated, {}
