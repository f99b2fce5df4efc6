"""Scoring every episode with the task's oracle, whatever reward the agent learns from.

Holds :class:`EpisodeRecord` (one finished episode) and :class:`OracleReturnMonitor`, the
outermost wrapper of an RL run. The agent may learn from the oracle, from a learnt model
in-process (``LocalReward``) or from the service (``RemoteReward``); the monitor runs the
task's oracle alongside on the true states, so every run is judged by what the oracle
wanted (the paper's RL figures plot oracle return).

Every Spectator reward wrapper keeps the environment's state first and appends the hidden
state after it (``[s ; h]``, docs/guide/client.md), so the true state is ``obs[:obs_dim]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from spectator.tasks.oracle import HiddenStateOracle

__all__ = ["EpisodeRecord", "OracleReturnMonitor"]


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode.

    Attributes:
        episode: 0-based index within the run.
        length: steps in the episode.
        env_steps: steps since the run started, this episode's included.
        oracle_return: the oracle's return over the episode's states.
        agent_return: the return of the reward the agent learnt from.
        seconds: wall time since the monitor was created.
        end_state: the task state the episode ended in (``[x, y]`` on the 2D tasks), so a
            run's file shows where an agent that stopped earning went instead.
        end_hidden: the oracle's hidden state at the end (Charger: the charge banked).
    """

    episode: int
    length: int
    env_steps: int
    oracle_return: float
    agent_return: float
    seconds: float
    end_state: tuple[float, ...] = ()
    end_hidden: tuple[float, ...] = ()


class OracleReturnMonitor(gym.Wrapper[Any, Any, Any, Any]):
    """Records each episode's oracle return and the return of the reward the agent sees.

    With the oracle's timing (Early et al. 2022, appendix E.1): at ``step(a_t)`` the oracle consumes
    ``s_t``, the state the agent acted on, before the environment moves; the last state of an
    episode is not scored. Finished episodes accumulate in :attr:`episodes`; ``on_episode`` (if
    given) is called with each.

    Args:
        env: the reward-wrapped environment; its observations start with the task state.
        oracle: the task's oracle (a fresh one: it keeps no state, but it is not shared).
        on_episode: called with every :class:`EpisodeRecord` as it finishes.

    Example:
        >>> from spectator.tasks.registry import make_env, make_oracle
        >>> env = OracleReturnMonitor(make_env("key", append_hidden=True), make_oracle("key"))
        >>> _ = env.reset(seed=0)
        >>> for _ in range(100):
        ...     _ = env.step(0)
        >>> len(env.episodes)
        1
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        oracle: HiddenStateOracle,
        *,
        on_episode: Any = None,
    ) -> None:
        super().__init__(env)
        shape = env.observation_space.shape
        if shape is None or len(shape) != 1 or shape[0] < oracle.obs_dim:
            raise ValueError(
                f"the {oracle.name} oracle scores the first {oracle.obs_dim} observation "
                f"features [{', '.join(oracle.obs_names)}], but the environment observes "
                f"{env.observation_space}"
            )
        self.oracle = oracle
        self.on_episode = on_episode
        self.episodes: list[EpisodeRecord] = []
        self._start = time.perf_counter()
        self._env_steps = 0
        self._state: NDArray[np.float32] | None = None
        self._hidden = oracle.initial_hidden()
        self._length = 0
        self._oracle_return = 0.0
        self._agent_return = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._begin(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._hidden, oracle_reward = self.oracle.step(self._hidden, self._state)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._length += 1
        self._env_steps += 1
        self._oracle_return += float(oracle_reward)
        self._agent_return += float(reward)
        self._state = self._task_state(obs)
        if terminated or truncated:
            record = EpisodeRecord(
                episode=len(self.episodes),
                length=self._length,
                env_steps=self._env_steps,
                oracle_return=self._oracle_return,
                agent_return=self._agent_return,
                seconds=time.perf_counter() - self._start,
                end_state=tuple(float(v) for v in self._state),
                end_hidden=tuple(float(v) for v in np.ravel(self._hidden)),
            )
            self.episodes.append(record)
            self._state = None
            if self.on_episode is not None:
                self.on_episode(record)
        return obs, reward, terminated, truncated, info

    def _begin(self, obs: Any) -> None:
        self._state = self._task_state(obs)
        self._hidden = self.oracle.initial_hidden()
        self._length = 0
        self._oracle_return = 0.0
        self._agent_return = 0.0

    def _task_state(self, obs: Any) -> NDArray[np.float32]:
        return np.asarray(obs, dtype=np.float32)[: self.oracle.obs_dim].copy()
