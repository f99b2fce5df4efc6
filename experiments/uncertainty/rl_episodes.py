"""An RL agent's late episodes, for the uncertainty study: :func:`oracle_agent_episodes`.

Trains the paper's agent (Early et al. 2022, appendix F: :class:`~experiments.rl.agents.DoubleDQN`
on a 2D task, :class:`~experiments.rl.agents.SplitLRSAC` on Lunar Lander) on the oracle's
reward with the oracle's hidden state appended to its observation (the ``oracle`` source of
``experiments.rl``), and keeps the task states (2D: ``[x, y]``; Lunar Lander: its 8-vector)
of its last episodes. A 2D episode is always 100 steps; a Lunar Lander one ends early when
the lander leaves the screen, so the states are kept zero-padded to the task's longest
episode beside each episode's length. The result is cached as an ``.npz`` (the states, the
lengths, the agent's oracle returns and a JSON record), so rerunning the study reuses it.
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

__all__ = ["LUNAR_TRAIN_FREQ", "RLEpisodes", "StateRecorder", "oracle_agent_episodes"]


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
    """The kept episodes' states ``(n, T, D)`` (zero past each episode's length), the
    agent's oracle ``returns (n,)``, a record of how they were made (task, agent, seed,
    episodes trained, settings, wall time), and the ``lengths (n,)`` (``None``: every
    episode is ``T`` steps, as on the 2D tasks)."""

    states: NDArray[np.float32]
    returns: NDArray[np.float64]
    record: dict[str, Any]
    lengths: NDArray[np.int64] | None = None

    def trajectories(self) -> list[NDArray[np.float32]]:
        """Each episode's states ``(L, D)``, its padding dropped."""
        if self.lengths is None:
            return list(self.states)
        return [s[:n] for s, n in zip(self.states, self.lengths, strict=True)]


#: Lunar Lander's SAC trains once every this many environment steps by default, as the
#: repository's Lunar Lander runs do (docs/paper/rl.md: a quarter of the paper's updates).
LUNAR_TRAIN_FREQ = 4


def _cache_path(
    cache: Path, task: str, episodes: int, keep: int, seed: int, train_freq: int | None
) -> Path:
    freq = "" if train_freq is None else f"-f{train_freq}"
    return cache / f"{task}-oracle-e{episodes}-k{keep}{freq}-s{seed:02d}.npz"


def _padded(episodes: list[NDArray[np.float32]], steps: int) -> NDArray[np.float32]:
    out = np.zeros((len(episodes), steps, episodes[0].shape[1]), dtype=np.float32)
    for k, states in enumerate(episodes):
        out[k, : len(states)] = states
    return out


def oracle_agent_episodes(
    task: str,
    *,
    episodes: int = 300,
    keep: int = 50,
    seed: int = 0,
    train_freq: int = LUNAR_TRAIN_FREQ,
    cache: Path | None = None,
    on_episode: Callable[[int, float], None] | None = None,
) -> RLEpisodes:
    """The last ``keep`` of ``episodes`` training episodes of an oracle agent.

    A 2D task's agent is DoubleDQN at the paper's settings (``DQNSettings()``); ε decays over
    the first half of the (reduced) budget, as over the first 200 of the paper's 400
    episodes. Lunar Lander's is SAC at the paper's settings (``SACSettings``) but for
    ``train_freq`` (one update every that many steps; the paper's is 1), as the repository's
    Lunar Lander runs (``runs/rl-lunar``, 800 episodes). With ``cache``, a finished result
    there is read back instead of trained again.
    """
    import torch
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

    from experiments.rl.agents import DQNSettings, SACSettings, make_dqn, make_sac
    from spectator.tasks.registry import get_task, make_env

    spec = get_task(task)
    lunar = spec.preset == "lunar"
    if lunar and train_freq < 1:
        raise ValueError(f"train_freq must be at least 1, got {train_freq}")
    freq = train_freq if lunar else None
    path = None if cache is None else _cache_path(cache, task, episodes, keep, seed, freq)
    if path is not None and path.exists():
        with np.load(path) as saved:
            lengths = saved["lengths"] if "lengths" in saved.files else None
            return RLEpisodes(
                saved["states"], saved["returns"], json.loads(str(saved["record"])), lengths
            )
    torch.set_num_threads(1)
    settings: DQNSettings | SACSettings = (
        SACSettings(train_freq=train_freq) if lunar else DQNSettings()
    )
    env = StateRecorder(make_env(task, append_hidden=True), spec.obs_dim, keep)

    class _Progress(StopTrainingOnMaxEpisodes):
        reported = 0

        def _on_step(self) -> bool:
            if on_episode is not None and env.finished > self.reported:
                self.reported = env.finished
                on_episode(env.finished, env.returns[-1])
            return super()._on_step()

    started = time.perf_counter()
    if isinstance(settings, SACSettings):
        agent: Any = make_sac(env, seed, settings)
    else:
        agent = make_dqn(env, seed, settings)
    agent.learn(total_timesteps=episodes * spec.max_steps, callback=_Progress(episodes))
    wall = time.perf_counter() - started
    env.close()
    kept = list(env.episodes)
    states = _padded(kept, spec.max_steps)
    lengths = np.array([len(s) for s in kept], dtype=np.int64)
    returns = np.asarray(env.returns, dtype=np.float64)
    record = {
        "task": task,
        "reward": "oracle (hidden state appended)",
        "agent": "SAC" if lunar else "DoubleDQN",
        "seed": seed,
        "episodes_trained": env.finished,
        "episodes_kept": len(states),
        "settings": settings.as_dict(),
        "wall_s": round(wall, 1),
        "mean_oracle_return_kept": float(returns.mean()),
    }
    if lunar:
        record["mean_length_kept"] = float(lengths.mean())
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp, states=states, lengths=lengths, returns=returns, record=json.dumps(record)
        )
        tmp.replace(path)
    return RLEpisodes(states, returns, record, lengths)
