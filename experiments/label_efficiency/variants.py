"""Other rules for picking return labels, tried against the served one: ``python -m
experiments.label_efficiency variant --rule half --task key --seed 0``.

Each rule replaces only how the *queried* strategy picks the next budget's episodes (the
study's :func:`~experiments.label_efficiency.study.run` otherwise: the same first random
labels, labellers, ensembles, budgets and scores); ``base`` and ``random`` are the study's own
two strategies, rerun beside them so that every rule is compared with the same code and the
same machine's arithmetic. Records go to ``runs/label_efficiency_variants/<rule>/<task>/``.

- ``base``: the served rule (``GET /v1/queries``: the members' return std, greedily with the
  diversity rule over the members' descriptors).
- ``random``: the study's random labels.
- ``half``: ``GET /v1/queries?strategy=hedged``: half the new labels by the served rule, the
  other half drawn at random among the rest (a hedge for the budgets where the members have
  learnt too little for their disagreement to mean anything).
- ``mix``: the served score, its diversity over the members' descriptors *and* the episode's
  own :func:`input_features` (so that the picks stay apart in what the episode did even where
  the members' views of it are alike).
- ``cover``: no model at all: the greedy diversity rule alone over :func:`input_features`
  (every score equal), a coverage design.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from experiments.label_efficiency import study
from spectator.models import MILRewardModel
from spectator.service.labels.query_select import (
    descriptors,
    draw_others,
    hedged_split,
    pick_episodes,
    return_scores,
)
from spectator.training.bags import Bags

__all__ = ["OUT", "RULES", "input_features", "run_rule"]

RULES = ("base", "random", "half", "mix", "cover")
OUT = Path("runs/label_efficiency_variants")

I64 = NDArray[np.int64]


def input_features(bags: Bags) -> NDArray[np.float64]:
    """Each bag's summary of its own observations, (N, 6·D), each column standardised over the
    bags: per observation dimension its mean, std, minimum and maximum over the bag's steps and
    its mean over the first and the second half of them (where the episode went, and in what
    order, coarsely)."""
    x = bags.observations.astype(np.float64)  # N, T, D
    lengths = bags.lengths
    steps = np.arange(x.shape[1])[None, :]
    valid = (steps < lengths[:, None])[..., None]
    n = lengths[:, None].astype(np.float64)
    mean = (x * valid).sum(1) / n
    std = np.sqrt(np.maximum(((x - mean[:, None]) ** 2 * valid).sum(1) / n, 0.0))
    low = np.where(valid, x, np.inf).min(1)
    high = np.where(valid, x, -np.inf).max(1)
    first = (steps < (lengths[:, None] // 2))[..., None]
    second = valid & ~first
    early = (x * first).sum(1) / np.maximum(first.sum(1), 1)
    late = (x * second).sum(1) / np.maximum(second.sum(1), 1)
    f = np.concatenate([mean, std, low, high, early, late], axis=1)
    sd = f.std(axis=0)
    z: NDArray[np.float64] = (f - f.mean(axis=0)) / np.where(sd > 1e-9, sd, 1.0)
    return z


def _picker(rule: str, seed: int) -> study.EpisodeQuery:
    def pick(models: list[MILRewardModel], pool: Bags, labelled: I64, n: int) -> I64:
        candidates = np.setdiff1d(np.arange(len(pool)), labelled)
        bags = pool.subset(candidates)
        if rule == "half":  # GET /v1/queries' strategy=hedged
            returns, hidden = study._views(models, bags)
            by, drawn = hedged_split(n)
            picked = pick_episodes(return_scores(returns), descriptors(returns, hidden), by)
            rng = np.random.default_rng([seed, 77, len(labelled)])
            others = draw_others(len(candidates), picked, drawn, rng)
            return candidates[np.asarray(picked + others, np.int64)]
        if rule == "cover":
            picks = pick_episodes(np.ones(len(candidates), np.float32), input_features(bags), n)
            return candidates[np.asarray(picks, np.int64)]
        returns, hidden = study._views(models, bags)
        d = np.concatenate([descriptors(returns, hidden), input_features(bags)], axis=1)
        picks = pick_episodes(return_scores(returns), d, n)
        return candidates[np.asarray(picks, np.int64)]

    return pick


def run_rule(
    rule: str,
    task: str,
    seed: int,
    budgets: tuple[int, ...] = (50, 100, 200, 400),
    out: Path = OUT,
    data: Path = Path("data/le"),
    test_bags: int = study.TEST_BAGS,
    max_epochs: int | None = None,
) -> dict[str, object]:
    """One run of ``rule`` (return labels), resumable as the study's runs are."""
    if rule not in RULES:
        raise SystemExit(f"unknown rule {rule!r}: one of {', '.join(RULES)}")
    strategy = "random" if rule == "random" else "queried"
    return study.run(
        task,
        "return",
        strategy,
        seed,
        budgets,
        out=out / rule,
        data=data,
        test_bags=test_bags,
        max_epochs=max_epochs,
        query=None if rule in ("base", "random") else _picker(rule, seed),
    )
