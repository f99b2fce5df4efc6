"""The Lunar Lander environment of the paper: gymnasium's, with only the off-screen ending.

Holds :data:`LUNAR_LANDER_ID`, :data:`LUNAR_EPISODE_STEPS`, the wrapper
:class:`OffScreenOnlyTermination` and the factory :func:`make_lunar_lander_env`.

Gymnasium 1.4's ``LunarLander.step`` ends an episode (``terminated=True``) in three cases:
``game_over`` (set by its contact listener when the lander's *body* touches the ground, i.e. a
crash), ``abs(x) >= 1`` (off screen), and ``not lander.awake`` (Box2D put the resting lander to
sleep, i.e. it landed and stopped). The paper's task (Early et al. 2022, appendix E.1) keeps only
the off-screen ending and runs to a 500-step limit, so that a landed lander can wait on the pad and
take off again. :class:`OffScreenOnlyTermination` therefore discards the inner ``terminated`` flag
and recomputes it as ``|x| > 1`` from the observation. Stepping on after ``game_over`` or sleep is
safe: gymnasium keeps no "done" state (the flag only changes the reward), and the engines' impulses
wake a sleeping body. The wrapper also drops gymnasium's reward (the environment is rewardless; the
oracle supplies rewards).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "LUNAR_EPISODE_STEPS",
    "LUNAR_LANDER_ID",
    "OffScreenOnlyTermination",
    "make_lunar_lander_env",
]

LUNAR_LANDER_ID = "LunarLanderContinuous-v3"
LUNAR_EPISODE_STEPS = 500

_Obs = NDArray[np.float32]
_Act = NDArray[np.float32]


class OffScreenOnlyTermination(
    gym.Wrapper[_Obs, _Act, _Obs, _Act], gym.utils.RecordConstructorArgs
):
    """Ends Lunar Lander episodes only when the lander leaves ``|x| <= 1``; pays no reward.

    Landing (the lander falling asleep) and crashing (its body touching the ground) no
    longer end the episode. ``info["crashed"]`` reports gymnasium's ``game_over`` flag.

    Example:
        >>> import gymnasium as gym
        >>> env = OffScreenOnlyTermination(
        ...     gym.make("LunarLanderContinuous-v3", max_episode_steps=500))
        >>> obs, info = env.reset(seed=0)
    """

    def __init__(self, env: gym.Env[_Obs, _Act]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action: _Act) -> tuple[_Obs, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _reward, _terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["crashed"] = bool(getattr(self.env.unwrapped, "game_over", False))
        off_screen = abs(float(obs[0])) > 1.0
        return obs, 0.0, off_screen, bool(truncated), info


def make_lunar_lander_env(
    *, max_episode_steps: int = LUNAR_EPISODE_STEPS, render_mode: str | None = None
) -> gym.Env[_Obs, _Act]:
    """``LunarLanderContinuous-v3`` with a 500-step limit, ending only off screen, rewardless.

    Wrap the result in :class:`~spectator.tasks.oracle_reward.OracleReward` with a
    :class:`~spectator.tasks.lunar_lander.LunarLanderOracle` to get the paper's reward.
    """
    if max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be at least 1, got {max_episode_steps}")
    inner = gym.make(LUNAR_LANDER_ID, max_episode_steps=max_episode_steps, render_mode=render_mode)
    return OffScreenOnlyTermination(inner)
