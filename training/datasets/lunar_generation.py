"""Class-balanced Lunar Lander datasets flown by scripted pilots (cap 0.2).

Holds :func:`fly_episode` (one episode of a
:class:`~spectator.training.datasets.lunar_controller.LanderPlan` through the paper's
environment), :func:`generate_lunar_bags` and :data:`REALISABLE_CLASSES`.

The paper (Early et al. 2022, appendix E.2) recycled 12,000 trajectories logged while training
oracle-rewarded SAC agents and kept 9,762 of them under the cap. Training those agents takes hours
of GPU, so here each episode's pilot is a scripted plan aimed at the realisable outcome class with
the fewest bags so far, the episode is classified, and it is kept if its actual class is under its
cap (``ceil(0.2 · N)``). Everything (environment seeds, plans, action noise) is drawn from one
generator, so a seed fixes the dataset.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from spectator.tasks.lunar_lander import LunarLanderOracle
from spectator.tasks.lunar_lander_env import LUNAR_EPISODE_STEPS, make_lunar_lander_env
from spectator.tasks.oracle import OracleTrace
from spectator.training.datasets.dataset import GeneratedBags
from spectator.training.datasets.lunar_controller import LanderPlan, ScriptedPilot, sample_plan
from spectator.training.datasets.nav_generation import GenerationError
from spectator.training.datasets.outcomes import accept_under_caps, get_outcome_space

__all__ = ["REALISABLE_CLASSES", "fly_episode", "generate_lunar_bags"]

# Flat indices of (pad_bin, take_off, hover_bin) in the (3, 2, 3) grid that can happen:
# never on the pad (0, no, 0); on it without take-off (1-49 | 50+, no, 0); on it then
# airborne again with each hover bin (1-49 | 50+, yes, 0 | 1-19 | 20+).
REALISABLE_CLASSES: tuple[int, ...] = (0, 6, 9, 10, 11, 12, 15, 16, 17)


def fly_episode(
    env: gym.Env[Any, Any], plan: LanderPlan, seed: int, rng: np.random.Generator
) -> NDArray[np.float32]:
    """The states ``(L, 8)`` of one episode: ``s_0`` … the last state an action was taken from.

    The episode runs until the 500-step limit or until the lander leaves ``|x| <= 1``;
    the off-screen state that ends it is not part of the bag (no reward is paid for it).
    """
    pilot = ScriptedPilot(plan, rng)
    state, _ = env.reset(seed=seed)
    states = np.zeros((LUNAR_EPISODE_STEPS, 8), dtype=np.float32)
    n = 0
    while n < LUNAR_EPISODE_STEPS:
        states[n] = state
        n += 1
        state, _, terminated, truncated, _ = env.step(pilot.act(state))
        if terminated or truncated:
            break
    return states[:n]


def generate_lunar_bags(
    n_bags: int,
    rng: np.random.Generator,
    *,
    max_episodes: int | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> GeneratedBags:
    """``n_bags`` scripted Lunar Lander episodes, each class capped at ``ceil(0.2 · n_bags)``.

    Args:
        n_bags: how many episodes to keep.
        rng: the only source of randomness.
        max_episodes: give up (``GenerationError``) after flying this many
            (default ``20 · n_bags``).
        on_progress: called after each episode with ``(kept: 0 or 1, flown so far)``.
    """
    if n_bags < 1:
        raise ValueError(f"the number of bags must be positive, got {n_bags}")
    limit = 20 * n_bags if max_episodes is None else max_episodes
    oracle = LunarLanderOracle()
    space = get_outcome_space("lunar_lander")
    caps = space.caps(n_bags)
    counts = np.zeros(space.n_classes, dtype=np.int64)
    obs = np.zeros((n_bags, LUNAR_EPISODE_STEPS, 8), dtype=np.float32)
    rewards = np.zeros((n_bags, LUNAR_EPISODE_STEPS), dtype=np.float32)
    hidden = np.zeros((n_bags, LUNAR_EPISODE_STEPS, 1), dtype=np.float32)
    lengths = np.zeros(n_bags, dtype=np.int64)
    outcomes = np.zeros(n_bags, dtype=np.int64)
    env = make_lunar_lander_env()
    kept = flown = 0
    try:
        while kept < n_bags:
            if flown >= limit:
                raise GenerationError(
                    f"gave up after {flown:,} Lunar Lander episodes with {kept} of {n_bags} bags"
                )
            # Aim at the least-filled class (ties at random): plans for the short-hover
            # classes miss more often, and this keeps the histogram near-uniform.
            fill = counts[list(REALISABLE_CLASSES)]
            least = np.flatnonzero(fill == fill.min())
            target = REALISABLE_CLASSES[int(least[rng.integers(len(least))])]
            plan = sample_plan(rng, target)
            states = fly_episode(env, plan, int(rng.integers(2**31 - 1)), rng)
            flown += 1
            trace = oracle.run(states)  # the scalar reference path: one episode at a time
            n = len(states)
            cls = space.classify(states[None], _batch(trace), np.array([n]))
            if len(accept_under_caps(cls, counts, caps, n_bags - kept)):
                obs[kept, :n] = states
                rewards[kept, :n] = trace.rewards
                hidden[kept, :n] = trace.hidden
                lengths[kept], outcomes[kept] = n, cls[0]
                kept += 1
                if on_progress is not None:
                    on_progress(1, flown)
            elif on_progress is not None:
                on_progress(0, flown)
    finally:
        env.close()
    return GeneratedBags(obs, rewards, hidden, lengths, outcomes, tried=flown)


def _batch(trace: OracleTrace) -> OracleTrace:
    """One trajectory's trace as a batch of one."""
    return OracleTrace(hidden=trace.hidden[None], rewards=trace.rewards[None])
