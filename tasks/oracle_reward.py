"""The ``OracleReward`` wrapper: a task's oracle as the environment's reward.

Holds :class:`OracleReward`, which gives the two oracle RL baselines of Early et al. 2022
(appendix F): ``append_hidden=True`` is "oracle" (the agent sees ``[s ; h]`` and the reward is
Markovian in it), ``append_hidden=False`` is "oracle without hidden state".
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.tasks.oracle import HiddenStateOracle

__all__ = ["OracleReward"]


class OracleReward(
    gym.Wrapper[NDArray[Any], Any, NDArray[np.float32], Any], gym.utils.RecordConstructorArgs
):
    """Replaces the wrapped environment's reward with an oracle's.

    On ``step(a_t)`` the oracle first consumes the current observation ``s_t``
    (``h_{t+1} = δ(h_t, s_t)``), the reward ``R(s_t, h_{t+1})`` is returned for this step,
    and the environment then moves to ``s_{t+1}`` (appendix E.1, footnote 6). With
    ``append_hidden=True`` the observation returned is ``[s_{t+1} ; h_{t+1}]`` (``[s_0 ; h_0]``
    after ``reset``), with the hidden dimensions bounded by the oracle's ``hidden_low`` and
    ``hidden_high``. ``info["oracle_hidden"]`` always carries ``h_{t+1}`` and
    ``info["env_reward"]`` the reward the environment itself returned.

    Args:
        env: an environment whose observations are the oracle's states (a 1-D ``Box``).
        oracle: the task's oracle.
        append_hidden: append the oracle's hidden state to every observation.

    Example:
        >>> from spectator.tasks import KeyOracle, NavigationEnv, OracleReward
        >>> env = OracleReward(NavigationEnv(), KeyOracle(), append_hidden=True)
        >>> obs, _ = env.reset(seed=1)
        >>> obs, reward, terminated, truncated, info = env.step(0)
        >>> float(obs[2]) in (0.0, 1.0)
        True
    """

    def __init__(
        self,
        env: gym.Env[NDArray[np.float32], Any],
        oracle: HiddenStateOracle,
        *,
        append_hidden: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, oracle=oracle, append_hidden=append_hidden)
        gym.Wrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or space.shape != (oracle.obs_dim,):
            raise ValueError(
                f"the {oracle.name} oracle scores observations of shape ({oracle.obs_dim},) "
                f"[{', '.join(oracle.obs_names)}], but the environment observes {space}"
            )
        self.oracle = oracle
        self.append_hidden = append_hidden
        if append_hidden:
            low = np.concatenate([space.low, np.asarray(oracle.hidden_low)]).astype(np.float32)
            high = np.concatenate([space.high, np.asarray(oracle.hidden_high)]).astype(np.float32)
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._state: NDArray[np.float32] | None = None
        self._hidden = oracle.initial_hidden()

    @property
    def hidden(self) -> NDArray[np.float64]:
        """The oracle's current hidden state (a copy)."""
        return self._hidden.copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._state = np.asarray(obs, dtype=np.float32)
        self._hidden = self.oracle.initial_hidden()
        info = dict(info)
        info["oracle_hidden"] = self.hidden
        return self._observe(self._state), info

    def step(self, action: Any) -> tuple[NDArray[Any], SupportsFloat, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._hidden, reward = self.oracle.step(self._hidden, self._state)
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        self._state = np.asarray(obs, dtype=np.float32)
        info = dict(info)
        info["oracle_hidden"] = self.hidden
        info["env_reward"] = float(env_reward)
        return self._observe(self._state), float(reward), terminated, truncated, info

    def _observe(self, state: NDArray[np.float32]) -> NDArray[Any]:
        if not self.append_hidden:
            return state
        return np.concatenate([state, self._hidden.astype(np.float32)])
