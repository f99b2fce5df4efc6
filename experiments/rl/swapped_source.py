"""A learnt reward source with one half swapped for the oracle's: :class:`SwappedSource`.

Holds :data:`Swap` / :data:`SWAPS` (the two ablations) and the wrapper that applies one, which
:func:`experiments.rl.experiment.make_reward_env` puts on an ablation run's learnt source; the
runs and their report are :mod:`experiments.rl.ablation`'s.
"""

from __future__ import annotations

from typing import Any, Literal, SupportsFloat, get_args

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.tasks.oracle import HiddenStateOracle

__all__ = ["SWAPS", "Swap", "SwappedSource"]

Swap = Literal["oracle-state", "oracle-reward"]
SWAPS: tuple[str, ...] = get_args(Swap)


class SwappedSource(gym.Wrapper[Any, Any, Any, Any]):
    """A learnt source with its reward or its appended state replaced by the oracle's.

    Wraps a ``LocalReward`` (or ``RemoteReward``) whose environment is an
    ``OracleReward(..., append_hidden=False)``: that environment's reward (the oracle's,
    ``info["spectator"].env_reward``) and hidden state (``info["oracle_hidden"]``) follow the
    learnt source's timing (docs/guide/client.md, "Timing: which state a reward belongs to"), so
    swapping keeps every step aligned.

    Args:
        env: the learnt source.
        swap: ``"oracle-state"`` or ``"oracle-reward"``.
        oracle: the task's oracle (for the bounds of its hidden state).
        obs_dim: the environment state's size (the observation's first entries).
    """

    def __init__(
        self, env: gym.Env[Any, Any], swap: Swap, oracle: HiddenStateOracle, obs_dim: int
    ) -> None:
        super().__init__(env)
        if swap not in SWAPS:
            raise ValueError(f"unknown swap {swap!r}: choose one of {', '.join(SWAPS)}")
        self.swap = swap
        self.obs_dim = obs_dim
        if swap == "oracle-state":
            space = env.observation_space
            assert isinstance(space, spaces.Box)
            low = np.concatenate([space.low[:obs_dim], np.asarray(oracle.hidden_low)])
            high = np.concatenate([space.high[:obs_dim], np.asarray(oracle.hidden_high)])
            self.observation_space = spaces.Box(
                low.astype(np.float32), high.astype(np.float32), dtype=np.float32
            )

    def _observe(self, obs: NDArray[Any], info: dict[str, Any]) -> NDArray[np.float32]:
        if self.swap != "oracle-state":
            return np.asarray(obs, dtype=np.float32)
        hidden = np.asarray(info["oracle_hidden"], dtype=np.float32)
        return np.concatenate([np.asarray(obs, dtype=np.float32)[: self.obs_dim], hidden])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observe(obs, info), info

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.swap == "oracle-reward":
            reward = info["spectator"].env_reward
        return self._observe(obs, info), reward, terminated, truncated, info
