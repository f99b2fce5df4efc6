"""Frozen Lake "fetch the key": the walkthrough's task (docs/your-own-task.md).

A standard gymnasium environment, ``FrozenLake-v1`` (4x4 map, ``is_slippery=False``, 100-step
limit), unchanged except for two things a user of Spectator would do:

- :class:`GridPosition` turns its ``Discrete(16)`` observation into a ``Box`` of two features,
  ``(row / 3, col / 3)``, as a reward model reads vectors;
- the reward is replaced by a history-dependent one, here written as an oracle so agents can
  be trained on the truth and every learnt reward judged by it.

The reward. The agent starts at home, the top-left square (0, 0). A key lies in the top-right
square (0, 3), at the end of the top row (holes below it). ``h`` is one bit, "the key has been
fetched": ``h_0 = 0``, ``h_{t+1} = 1`` once the agent has acted in the key square. Every step
the agent then acts in the home square pays 1 (``R(s_t, h_{t+1}) = [s_t = home] · h_{t+1}``);
nothing else pays. So the best an agent can do is fetch the key (3 steps out, 3 back) and stay
home (pushing into the wall) for the rest of the 100 steps: a return of 94.

The state does not show the bit: at home, and on the two squares between home and the key,
an agent must act one way before the fetch and another way after. An agent that sees only
its position cannot do both (a deterministic one earns nothing; a stochastic one pays in
wasted steps and falls in the lake), so the reward is not Markovian in the position, and is
in ``[position ; h]``.

The label of an episode is its return, a function of its states only (:func:`fetch_return`),
the kind of function a user passes to ``EpisodeRecorder(label=...)``.

Timing follows the project's convention (``spectator.tasks.oracle``): ``step(a_t)`` returns the
reward of ``s_t``, the state the action was taken in.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from spectator.tasks.oracle import HiddenStateOracle
from spectator.tasks.oracle_reward import OracleReward

__all__ = [
    "BEST_RETURN",
    "ENV_ID",
    "HOME",
    "KEY",
    "OBS_NAMES",
    "FetchOracle",
    "GridPosition",
    "HiddenReward",
    "base_env",
    "fetch_return",
    "fetch_rewards",
    "make_env",
]

ENV_ID = "FrozenLake-v1"
SIZE = 4  # the default 4x4 map
HOME = (0, 0)  # (row, col): the start square
KEY = (0, 3)  # the top-right square
OBS_NAMES = ("row", "col")
MAX_STEPS = 100  # FrozenLake-v1's time limit
BEST_RETURN = float(MAX_STEPS - 6)  # 3 steps to the key, 3 back, then home to the end


def _feature(square: tuple[int, int]) -> NDArray[np.float64]:
    return np.array(square, dtype=np.float64) / (SIZE - 1)


_HOME, _KEY = _feature(HOME), _feature(KEY)


def _at(states: NDArray[np.floating], square: NDArray[np.float64]) -> NDArray[np.bool_]:
    close = np.abs(np.asarray(states, dtype=np.float64)[..., :2] - square) < 1e-3
    return np.asarray(np.all(close, axis=-1), dtype=bool)


class GridPosition(
    gym.ObservationWrapper[NDArray[np.float32], Any, Any], gym.utils.RecordConstructorArgs
):
    """``Discrete(rows * cols)`` square index → ``Box`` ``(row / (rows-1), col / (cols-1))``."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        desc = np.asarray(env.unwrapped.desc)  # type: ignore[attr-defined]
        self.rows, self.cols = desc.shape
        self.observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)

    def observation(self, observation: Any) -> NDArray[np.float32]:
        row, col = divmod(int(observation), self.cols)
        return np.array([row / (self.rows - 1), col / (self.cols - 1)], dtype=np.float32)


def base_env(**kwargs: Any) -> GridPosition:
    """``FrozenLake-v1`` (4x4, not slippery) observing ``(row / 3, col / 3)``, its own reward."""
    return GridPosition(gym.make(ENV_ID, is_slippery=False, **kwargs))


def fetch_rewards(observations: ArrayLike) -> NDArray[np.float64]:
    """The per-step rewards of one episode's states ``(T, 2)``: 1 at home once the key is held."""
    obs = np.asarray(observations, dtype=np.float64)
    fetched = np.logical_or.accumulate(_at(obs, _KEY)) if len(obs) else np.zeros(0, bool)
    return (_at(obs, _HOME) & fetched).astype(np.float64)


def fetch_return(observations: ArrayLike, rewards: Any = None) -> float:
    """An episode's return label (an ``EpisodeRecorder`` label function; ``rewards`` unused)."""
    return float(fetch_rewards(observations).sum())


class FetchOracle(HiddenStateOracle):
    """``h_{t+1} = 1 if s_t = KEY else h_t``; ``R(s_t, h_{t+1}) = [s_t = HOME] · h_{t+1}``.

    Example:
        >>> oracle = FetchOracle()
        >>> h = oracle.reset()
        >>> h, r = oracle.step(h, [0, 0]); r  # home, no key
        0.0
        >>> h, r = oracle.step(h, [0, 1 / 3]); float(h[0])
        0.0
        >>> h, r = oracle.step(h, [0, 1]); float(h[0])  # the key square
        1.0
        >>> h, r = oracle.step(h, [0, 0]); r
        1.0
    """

    name: ClassVar[str] = "lake_fetch"
    obs_names: ClassVar[tuple[str, ...]] = OBS_NAMES
    hidden_names: ClassVar[tuple[str, ...]] = ("has_key",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def reset(self) -> NDArray[np.float64]:
        return self.initial_hidden()

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        s = np.asarray(state, dtype=np.float64)
        h = 1.0 if bool(_at(s, _KEY)) else float(np.asarray(hidden, dtype=np.float64)[0])
        return np.array([h]), float(h if bool(_at(s, _HOME)) else 0.0)

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        h = np.where(_at(states, _KEY), 1.0, np.asarray(hidden, dtype=np.float64)[:, 0])
        return h[:, None], np.where(_at(states, _HOME), h, 0.0)


class HiddenReward(OracleReward):
    """The lake with :class:`FetchOracle`'s reward (``append_hidden``: observe ``[s ; h]``)."""

    def __init__(self, env: gym.Env[NDArray[np.float32], Any], append_hidden: bool = False):
        super().__init__(env, FetchOracle(), append_hidden=append_hidden)


def make_env(append_hidden: bool = False) -> HiddenReward:
    """:func:`base_env` with the true (oracle) reward; ``append_hidden`` adds the true bit."""
    return HiddenReward(base_env(), append_hidden=append_hidden)
