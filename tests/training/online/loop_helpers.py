"""What the loop tests share: a tiny task whose reward needs memory, its oracle return, and a
small loop configuration that runs in seconds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.training.online import LoopConfig

__all__ = ["STEPS", "FlashEnv", "flash_return", "small_config"]

STEPS = 8


def _reward(seen: bool, state: NDArray[Any]) -> float:
    return 1.0 if seen and state[0] >= 0.5 else 0.0


def flash_return(observations: NDArray[Any]) -> float:
    """Steps on the right half (x >= 0.5) after the light flashed (flash > 0.5): the reward
    depends on a flash the current state no longer shows."""
    seen, total = False, 0.0
    for state in observations:
        total += _reward(seen, state)
        seen = seen or bool(state[1] > 0.5)
    return total


class FlashEnv(gym.Env[NDArray[np.float32], int]):
    """Eight steps on a line: observes [x, flash]; the light flashes once, at step 1, 2 or 3;
    actions move left or right by 0.25. Its reward is :func:`flash_return`'s, per step."""

    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        self.t, self.x, self.seen = 0, 0.5, False
        self.flash_at = int(self.np_random.integers(1, 4))
        return self._obs(), {}

    def _obs(self) -> NDArray[np.float32]:
        return np.array([self.x, float(self.t == self.flash_at)], np.float32)

    def step(self, action: int) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        state = self._obs()
        reward = _reward(self.seen, state)
        self.seen = self.seen or bool(state[1] > 0.5)
        self.x = float(np.clip(self.x + (0.25 if action == 1 else -0.25), 0.0, 1.0))
        self.t += 1
        return self._obs(), reward, False, self.t >= STEPS, {}


def small_config(directory: Path, **changes: Any) -> LoopConfig:
    """A loop on the flash task that runs in seconds: 10 labels every 80 steps (10 episodes),
    a retrain every 20, three epochs each, a small DQN."""
    options: dict[str, Any] = {
        "task": "flash",
        "directory": directory,
        "budget": 40,
        "labels_per_round": 10,
        "label_every": 80,
        "retrain_every": 20,
        "retrain_epochs": 3,
        "env_steps": 480,
        "checkpoint_every": 100,
        "learning_starts": 32,
        "tolerance": 1e9,
        "sync_retrain": True,
        "loop_id": "t0",
        "agent_options": {
            "policy_kwargs": {"net_arch": [16]},
            "batch_size": 16,
            "buffer_size": 5000,
            "train_freq": 4,
        },
    }
    options.update(changes)
    return LoopConfig(**options)
