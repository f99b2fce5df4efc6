"""Class-balanced random-action datasets for the 2D tasks (Early et al. 2022, appendix E.2).

Holds :func:`random_walks` (uniform random actions through the navigation dynamics, many
trajectories at once) and :func:`generate_nav_bags` (generate-and-select under the outcome
caps of :mod:`spectator.training.datasets.outcomes`) and :class:`GenerationError`.

Generation is vectorised across a batch of trajectories: the dynamics are
:func:`spectator.tasks.navigation.nav_transition` (the environment's own step) and the rewards come
from the oracle's ``step_batch``. The batch is filtered in order with exactly the sequential
keep-while-under-cap rule, so the result depends only on the seed and the batch size.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from spectator.tasks.navigation import (
    ACTION_NAMES,
    EPISODE_STEPS,
    NOISE_STD,
    nav_transition,
    sample_spawn,
)
from spectator.tasks.registry import get_task, make_oracle
from spectator.training.datasets.dataset import GeneratedBags
from spectator.training.datasets.outcomes import accept_under_caps, get_outcome_space

__all__ = ["DEFAULT_BATCH", "GenerationError", "generate_nav_bags", "random_walks"]

DEFAULT_BATCH = 8192


class GenerationError(RuntimeError):
    """Generation could not fill the dataset (its classes' caps sum to too little, say)."""


def random_walks(
    rng: np.random.Generator, n: int, steps: int = EPISODE_STEPS, noise_std: float = NOISE_STD
) -> NDArray[np.float32]:
    """``n`` trajectories of ``steps`` states ``(n, steps, 2)`` under uniform random actions.

    ``s_0`` is a spawn position; ``s_{t+1} = nav_transition(s_t, a_t, ε_t)`` with ``a_t``
    uniform over the five actions and ``ε_t ~ N(0, noise_std²)`` per axis. The action taken
    from the last state would not be scored, so ``steps - 1`` actions are drawn.
    """
    states = np.empty((n, steps, 2), dtype=np.float32)
    states[:, 0] = sample_spawn(rng, n)
    actions = rng.integers(0, len(ACTION_NAMES), size=(n, steps - 1))
    noise = rng.normal(0.0, noise_std, size=(n, steps - 1, 2))
    for t in range(1, steps):
        states[:, t] = nav_transition(states[:, t - 1], actions[:, t - 1], noise[:, t - 1])
    return states


def generate_nav_bags(
    task: str,
    n_bags: int,
    rng: np.random.Generator,
    *,
    batch_size: int = DEFAULT_BATCH,
    max_rollouts: int = 200_000_000,
    on_progress: Callable[[int, int], None] | None = None,
) -> GeneratedBags:
    """``n_bags`` random-action trajectories of ``task``, kept while their class is under its cap.

    Args:
        task: ``timer``, ``moving``, ``key`` or ``charger``.
        n_bags: how many to keep.
        rng: the only source of randomness.
        batch_size: trajectories simulated per round (part of what the result depends on).
        max_rollouts: give up (``GenerationError``) after simulating this many.
        on_progress: called after each round with ``(kept in this round, simulated so far)``.
    """
    spec = get_task(task)
    if spec.preset != "nav2d":
        raise ValueError(f"{task!r} is not a 2D navigation task")
    if n_bags < 1:
        raise ValueError(f"the number of bags must be positive, got {n_bags}")
    oracle = make_oracle(task)
    space = get_outcome_space(task)
    caps = space.caps(n_bags)
    counts = np.zeros(space.n_classes, dtype=np.int64)
    full_length = np.full(batch_size, spec.max_steps, dtype=np.int64)
    parts: list[
        tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]
    ] = []
    kept = tried = 0
    while kept < n_bags:
        if tried >= max_rollouts:
            raise GenerationError(
                f"gave up on {task} after {tried:,} rollouts with {kept} of {n_bags} bags: "
                "the remaining outcome classes are too rare under random actions"
            )
        states = random_walks(rng, batch_size, spec.max_steps)
        trace = oracle.run_batch(states)
        classes = space.classify(states, trace, full_length)
        idx = accept_under_caps(classes, counts, caps, n_bags - kept)
        parts.append((states[idx], trace.rewards[idx], trace.hidden[idx], classes[idx]))
        kept += len(idx)
        tried += batch_size
        if on_progress is not None:
            on_progress(len(idx), tried)
    obs, rewards, hidden, outcomes = (np.concatenate(a) for a in zip(*parts, strict=True))
    return GeneratedBags(
        observations=obs.astype(np.float32),
        rewards=rewards.astype(np.float32),
        hidden=hidden.astype(np.float32),
        lengths=np.full(n_bags, spec.max_steps, dtype=np.int64),
        outcomes=outcomes.astype(np.int64),
        tried=tried,
    )
