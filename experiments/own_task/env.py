"""CartPole "left, then right": a standard gymnasium environment with a non-Markovian reward.

Not one of the tasks of Early et al. 2022 (toy bags, 2D navigation, Lunar Lander): the
environment is ``CartPole-v1`` unchanged, only its reward is replaced by an oracle's.

Reward (per state ``s_t = (x, x_dot, theta, theta_dot)`` an action is taken in):

- hidden state: one bit, ``h_0 = 0``; ``h_{t+1} = 1 if x_t < LEFT (-0.15) else h_t``;
- reward: ``R(s_t, h_{t+1}) = ALIVE (1) + BONUS (1) · h_{t+1} · [x_t > RIGHT (+0.15)]``.

So balancing is rewarded first (+1 a step, as CartPole's own reward), and an agent that has
visited the left of the track earns a second +1 for every step it then spends right of +0.15.
At x > 0.15 a memoryless agent cannot tell whether the bonus is on (it must still go left) or
not; with the bit appended (``append_hidden=True``) the reward is Markovian in ``[s ; h]``.
Thresholds of ±0.5 and ±0.3 were tried first: PPO (baselines.py) then only learnt to balance
(return 500, no bonus) in 150k steps, as a balancing agent rarely strays that far; at ±0.15
its exploration finds the bonus.

The oracle follows the project's timing (``spectator.tasks.oracle``): at step t it first
updates ``h_{t+1} = δ(h_t, s_t)``, then pays ``R(s_t, h_{t+1})``. :class:`HiddenReward` is
``spectator.tasks.OracleReward`` with this oracle: ``step(a_t)`` returns the reward of s_t and
the observation ``[s_{t+1} ; h_{t+1}]`` (``[s_0 ; h_0]`` after ``reset``), the convention of
the project's reward wrappers (client/reward_wrapper.py), so agents on this oracle and on a
learnt reward served over HTTP are comparable.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from spectator.tasks.oracle import HiddenStateOracle
from spectator.tasks.oracle_reward import OracleReward

__all__ = [
    "ALIVE",
    "BONUS",
    "ENV_ID",
    "LEFT",
    "RIGHT",
    "HiddenReward",
    "LeftThenRightOracle",
    "make_env",
]

ENV_ID = "CartPole-v1"
LEFT = -0.15  # the cart must have been left of this x at some earlier step ...
RIGHT = 0.15  # ... for a step right of this x to pay the bonus
ALIVE = 1.0  # paid for every step (CartPole's own reward)
BONUS = 1.0  # paid on top for every step right of RIGHT once the left has been visited


class LeftThenRightOracle(HiddenStateOracle):
    """``h_{t+1} = 1 if x_t < LEFT else h_t``; ``R = ALIVE + BONUS · h_{t+1} · [x_t > RIGHT]``.

    Numpy only, no state kept between calls: one object scores any number of trajectories.

    Example:
        >>> oracle = LeftThenRightOracle()
        >>> h = oracle.reset()
        >>> h, r = oracle.step(h, [0.6, 0, 0, 0]); r  # right, before the left visit
        1.0
        >>> h, r = oracle.step(h, [-0.6, 0, 0, 0]); r  # the left visit sets the bit
        1.0
        >>> h, r = oracle.step(h, [0.6, 0, 0, 0]); r, float(h[0])
        (2.0, 1.0)
    """

    name: ClassVar[str] = "cartpole_left_right"
    obs_names: ClassVar[tuple[str, ...]] = ("x", "x_dot", "theta", "theta_dot")
    hidden_names: ClassVar[tuple[str, ...]] = ("visited_left",)
    hidden_low: tuple[float, ...] = (0.0,)
    hidden_high: tuple[float, ...] = (1.0,)

    def __init__(
        self, left: float = LEFT, right: float = RIGHT, alive: float = ALIVE, bonus: float = BONUS
    ) -> None:
        if not left < right:
            raise ValueError(f"need left < right, got {left} and {right}")
        self.left, self.right, self.alive, self.bonus = left, right, alive, bonus

    def initial_hidden(self) -> NDArray[np.float64]:
        return np.zeros(1)

    def reset(self) -> NDArray[np.float64]:
        """``h_0`` (the same as :meth:`initial_hidden`)."""
        return self.initial_hidden()

    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        x = float(np.asarray(state, dtype=np.float64)[0])
        h = 1.0 if x < self.left else float(np.asarray(hidden, dtype=np.float64)[0])
        reward = self.alive + (self.bonus * h if x > self.right else 0.0)
        return np.array([h]), float(reward)

    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.asarray(states, dtype=np.float64)[:, 0]
        h = np.where(x < self.left, 1.0, np.asarray(hidden, dtype=np.float64)[:, 0])
        reward = self.alive + np.where(x > self.right, self.bonus * h, 0.0)
        return h[:, None], reward


class HiddenReward(OracleReward):
    """``env``'s reward replaced by :class:`LeftThenRightOracle`'s (optionally ``[s ; h]``).

    ``info["oracle_hidden"]`` carries ``h_{t+1}``, ``info["env_reward"]`` CartPole's own reward.

    Example:
        >>> env = HiddenReward(gym.make(ENV_ID), append_hidden=True)
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape, float(obs[-1])
        ((5,), 0.0)
    """

    def __init__(
        self,
        env: gym.Env[NDArray[np.float32], Any],
        append_hidden: bool = False,
        oracle: LeftThenRightOracle | None = None,
    ) -> None:
        super().__init__(env, oracle or LeftThenRightOracle(), append_hidden=append_hidden)


def make_env(append_hidden: bool = False, **oracle_kwargs: float) -> HiddenReward:
    """``CartPole-v1`` (500-step limit) with the left-then-right reward."""
    return HiddenReward(
        gym.make(ENV_ID), append_hidden=append_hidden, oracle=LeftThenRightOracle(**oracle_kwargs)
    )
