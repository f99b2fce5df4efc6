"""A tiny deterministic environment whose observations say which step they belong to, and an
episode runner, for the recording tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["Counter", "run_episode"]


class Counter(gym.Env[np.ndarray, int]):
    """s_t = [t, 10 t + action of step t - 1]; reward of step(a_t) = 100 + t; ends after
    ``length`` steps (terminated, or truncated if ``truncate``)."""

    def __init__(self, length: int = 4, truncate: bool = False) -> None:
        self.length = length
        self.truncate = truncate
        self.observation_space = spaces.Box(-1e6, 1e6, (2,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return np.array([0, 0], np.float32), {"at": 0}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        reward = 100.0 + self.t
        self.t += 1
        obs = np.array([self.t, 10 * self.t + action], np.float32)
        ended = self.t >= self.length
        return obs, reward, ended and not self.truncate, ended and self.truncate, {"at": self.t}


def run_episode(
    env: gym.Env[Any, Any], actions: list[int], seed: int | None = None
) -> dict[str, Any]:
    """One episode: what the agent saw (every observation), rewards and the last info."""
    obs, info = env.reset(seed=seed)
    seen, rewards = [obs], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        seen.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return {"seen": np.stack(seen), "rewards": np.asarray(rewards), "info": info}
