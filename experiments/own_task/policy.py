"""The scripted policy that collects label data for the CartPole "left, then right" task.

A linear balancing controller (push right iff ``K · (x - x*, x_dot, theta, theta_dot) > 0``,
``K = (1, 1.6, 18, 2.8)``, hand-tuned: it holds the pole up and moves the cart to a set-point
``x*``, about 0.5 track units per 100 steps) whose set-point drifts. Each episode draws
waypoints ``side · U(0, 1)`` held for 80-200 steps each; the first side is ±1 at random and
each next waypoint switches side with probability 0.6. At every step the action is uniformly
random with a per-episode probability ``eps ~ U(0, 0.4)`` (some episodes fall early).
Uniform waypoints in [-1.3, 1.3] were tried first (for thresholds ±0.5): only about 20% of
episodes then earned the bonus, as the controller is slow; alternating sides gives 40-50%.
Some episodes go left then right (bonus), some right first or one side only, so the return
labels vary and the bonus is not a function of where the cart is
(tests/experiments/test_own_task.py).

:func:`collect` follows the project's timing (client/reward_wrapper.py): an episode's
observations are s_0 ... s_{T-1}, the states an action was taken in, and ``rewards[t]`` is the
oracle's reward ``R(s_t, h_{t+1})`` returned by the step taken in s_t; the final state, in
which no action is taken, is never scored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from experiments.own_task.env import HiddenReward, make_env

__all__ = ["GAINS", "Episode", "ScriptedPolicy", "collect"]

GAINS = np.array([1.0, 1.6, 18.0, 2.8])  # on (x - x*, x_dot, theta, theta_dot)
WAYPOINT_RANGE = (0.0, 1.0)  # a waypoint's distance from x = 0 (uniform)
HOLD_STEPS = (80, 200)  # each waypoint is held for this many steps (uniform, inclusive)
SWITCH_PROB = 0.6  # the probability that the next waypoint is on the other side
MAX_EPS = 0.4  # per-episode probability of a random action, drawn from U(0, MAX_EPS)
MAX_STEPS = 500  # CartPole-v1's time limit

Episode = tuple[NDArray[np.float32], NDArray[np.float64], float]


@dataclass
class ScriptedPolicy:
    """One episode's randomised controller: call :meth:`act` once per step, in order."""

    setpoints: NDArray[np.float64]  # (MAX_STEPS,) the set-point at every step
    eps: float
    rng: np.random.Generator

    @classmethod
    def sample(cls, rng: np.random.Generator) -> ScriptedPolicy:
        """Draws the waypoints, their hold times and ``eps`` from ``rng``."""
        setpoints = np.empty(MAX_STEPS)
        t, side = 0, float(rng.choice([-1.0, 1.0]))
        while t < MAX_STEPS:
            hold = int(rng.integers(HOLD_STEPS[0], HOLD_STEPS[1] + 1))
            setpoints[t : t + hold] = side * rng.uniform(*WAYPOINT_RANGE)
            t += hold
            if rng.random() < SWITCH_PROB:
                side = -side
        return cls(setpoints=setpoints, eps=float(rng.uniform(0.0, MAX_EPS)), rng=rng)

    def act(self, obs: NDArray[np.floating], t: int) -> int:
        if self.rng.random() < self.eps:
            return int(self.rng.integers(2))
        s = np.asarray(obs[:4], dtype=np.float64)
        u = GAINS[0] * (s[0] - self.setpoints[t]) + GAINS[1:] @ s[1:]
        return int(u > 0.0)


def collect(n_episodes: int, seed: int, env: HiddenReward | None = None) -> list[Episode]:
    """``n_episodes`` episodes of the scripted policy: ``(observations (T, 4) float32,
    rewards (T,) float64, return)`` each; the same ``seed`` gives the same episodes."""
    env = env if env is not None else make_env(append_hidden=False)
    rng = np.random.default_rng(seed)
    episodes: list[Episode] = []
    for i in range(n_episodes):
        policy = ScriptedPolicy.sample(rng)
        obs, _ = env.reset(seed=seed * 100_003 + i)
        states, rewards = [], []
        for t in range(MAX_STEPS):
            states.append(np.asarray(obs[:4], dtype=np.float32))
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs, t))
            rewards.append(float(reward))
            if terminated or truncated:
                break
        r = np.asarray(rewards)
        episodes.append((np.stack(states), r, float(r.sum())))
    return episodes


def summarise(episodes: list[Episode]) -> dict[str, float]:
    """The spread of returns, episode lengths and how many episodes earn any bonus."""
    returns = np.array([e[2] for e in episodes])
    lengths = np.array([len(e[1]) for e in episodes])
    bonus = returns - lengths  # ALIVE = 1: what the bonus added
    return {
        "episodes": float(len(episodes)),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        **{f"return_p{q}": float(np.percentile(returns, q)) for q in (0, 10, 25, 50, 75, 90, 100)},
        "length_mean": float(lengths.mean()),
        "full_length_fraction": float((lengths == MAX_STEPS).mean()),
        "bonus_fraction": float((bonus > 0).mean()),
        "bonus_mean_when_earned": float(bonus[bonus > 0].mean()) if (bonus > 0).any() else 0.0,
    }


if __name__ == "__main__":
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    print(json.dumps(summarise(collect(n, seed=0)), indent=2))
