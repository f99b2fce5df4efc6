"""An RL agent's late episodes, for the uncertainty study: :func:`oracle_agent_episodes`.

Trains the paper's 2D agent (:class:`~experiments.rl.agents.DoubleDQN`, Early et al. 2022,
appendix F) on the oracle's reward with the oracle's hidden state appended to its
observation (the ``oracle`` source of ``experiments.rl``), on a reduced budget, and keeps
the task states ``[x, y]`` of its last episodes. The result is cached as an ``.npz`` (the
states, the agent's oracle returns and a JSON record), so rerunning the study reuses it.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["RLEpisodes", "StateRecorder", "oracle_agent_episodes"]


class StateRecorder(gym.Wrapper[Any, Any, Any, Any]):
    """Keeps the task states ``s_0 … s_{T−1}`` (the first ``obs_dim`` observation features)
    and the reward's return of the last ``keep`` finished episodes."""

    def __init__(self, env: gym.Env[Any, Any], obs_dim: int, keep: int) -> None:
        super().__init__(env)
        self.obs_dim = obs_dim
        self.episodes: deque[NDArray[np.float32]] = deque(maxlen=keep)
        self.returns: deque[float] = deque(maxlen=keep)
        self.finished = 0
        self._states: list[NDArray[np.float32]] = []
        self._return = 0.0

    def _state(self, obs: Any) -> NDArray[np.float32]:
        return np.asarray(obs, dtype=np.float32)[: self.obs_dim].copy()

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._states, self._return = [self._state(obs)], 0.0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        if terminated or truncated:
            self.episodes.append(np.stack(self._states))
            self.returns.append(self._return)
            self.finished += 1
        else:
            self._states.append(self._state(obs))
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class RLEpisodes:
    """The kept episodes ``states (n, T, 2)``, the agent's oracle ``returns (n,)``, and a
    record of how they were made (task, seed, episodes trained, settings, wall time)."""

    states: NDArray[np.float32]
    returns: NDArray[np.float64]
    record: dict[str, Any]


def _cache_path(cache: Path, task: str, episodes: int, keep: int, seed: int) -> Path:
    return cache / f"{task}-oracle-e{episodes}-k{keep}-s{seed:02d}.npz"


def oracle_agent_episodes(
    task: str,
    *,
    episodes: int = 300,
    keep: int = 50,
    seed: int = 0,
    cache: Path | None = None,
    on_episode: Callable[[int, float], None] | None = None,
) -> RLEpisodes:
    """The last ``keep`` of ``episodes`` training episodes of an oracle DoubleDQN agent.

    The agent's settings are the paper's (``DQNSettings()``); ε decays over the first half
    of the (reduced) budget, as over the first 200 of the paper's 400 episodes. With
    ``cache``, a finished result there is read back instead of trained again.
    """
    import torch
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

    from experiments.rl.agents import DQNSettings, make_dqn
    from spectator.tasks.registry import get_task, make_env

    path = None if cache is None else _cache_path(cache, task, episodes, keep, seed)
    if path is not None and path.exists():
        with np.load(path) as saved:
            return RLEpisodes(saved["states"], saved["returns"], json.loads(str(saved["record"])))
    torch.set_num_threads(1)
    spec = get_task(task)
    settings = DQNSettings()
    env = StateRecorder(make_env(task, append_hidden=True), spec.obs_dim, keep)

    class _Progress(StopTrainingOnMaxEpisodes):
        reported = 0

        def _on_step(self) -> bool:
            if on_episode is not None and env.finished > self.reported:
                self.reported = env.finished
                on_episode(env.finished, env.returns[-1])
            return super()._on_step()

    started = time.perf_counter()
    agent = make_dqn(env, seed, settings)
    agent.learn(total_timesteps=episodes * spec.max_steps, callback=_Progress(episodes))
    wall = time.perf_counter() - started
    env.close()
    states = np.stack(list(env.episodes)).astype(np.float32)
    returns = np.asarray(env.returns, dtype=np.float64)
    record = {
        "task": task,
        "reward": "oracle (hidden state appended)",
        "agent": "DoubleDQN",
        "seed": seed,
        "episodes_trained": env.finished,
        "episodes_kept": len(states),
        "settings": settings.as_dict(),
        "wall_s": round(wall, 1),
        "mean_oracle_return_kept": float(returns.mean()),
    }
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, states=states, returns=returns, record=json.dumps(record))
        tmp.replace(path)
    return RLEpisodes(states, returns, record)
