"""The uncertainty study (issue 20): does an ensemble's spread mean something?

For each 2D task and Lunar Lander, on the test split of the split its members shared,
:func:`study_task` measures

1. accuracy: each member's, the ensemble mean's and the median member's test return and
   reward MSE (:func:`~spectator.training.metrics.evaluate_bags`, label-scaled);
2. rank correlation (Spearman) between each test bag's ``return_std`` and its absolute
   return error, and, over every step, between ``reward_std`` and the absolute reward error;
3. the std, the oracle's error and the AUROC of ``return_std`` against the test bags on
   trajectories the training data did not look like. On a 2D task: a scripted goal-directed
   policy (``goal``), trajectories that stay in the cells the training bags visited least
   (``rare``), and an oracle DoubleDQN agent's late episodes (``rl``, where trained). On
   Lunar Lander (:mod:`experiments.uncertainty.lunar_families`): uniformly random actions
   (``random``), a pilot that holds one of the position cells the training bags visited
   least (``rare``), and an oracle SAC agent's late episodes (``rl``, where trained).

``python -m experiments.uncertainty`` runs it and writes ``<out>/<task>.json`` and
``<out>/summary.csv``; ``python -m experiments.uncertainty.report`` draws the figures and
the page (docs/guide/uncertainty.md).
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.uncertainty.lunar_families import (
    GROUND_CEILING,
    HOLD_NOISE,
    PositionGrid,
    hold_cell_episodes,
    holdable_cells,
    position_histogram,
    random_action_episodes,
    rarest_holdable_cells,
)
from experiments.uncertainty.rl_episodes import LUNAR_TRAIN_FREQ
from experiments.uncertainty.stats import auroc, spearman, spearman_ci
from experiments.uncertainty.trajectories import (
    GOAL_TASKS,
    goal_directed_episodes,
    rarest_cells,
    stay_in_cells,
    visit_histogram,
)

__all__ = [
    "FAMILIES",
    "LUNAR_FAMILIES",
    "LUNAR_TASK",
    "NAV_TASKS",
    "STUDY_TASKS",
    "EnsembleSource",
    "find_ensemble",
    "main",
    "study_task",
    "write_summary_csv",
]

NAV_TASKS: tuple[str, ...] = ("timer", "moving", "key", "charger")
LUNAR_TASK = "lunar_lander"
#: Every task the study takes: the 2D ones and Lunar Lander (its own families:
#: :data:`LUNAR_FAMILIES`).
STUDY_TASKS: tuple[str, ...] = (*NAV_TASKS, LUNAR_TASK)
#: What the report says of a result with test bags only (Lunar Lander's before it had its
#: own families; kept so that such a result still renders).
TEST_ONLY = "test bags only: the generated families are built for the 2D tasks"
#: The 2D tasks' trajectory families.
FAMILIES: dict[str, str] = {
    "test": "the test split's random-policy bags (in distribution)",
    "goal": "a scripted goal-directed policy, ε = {epsilon}: {policy}",
    "rare": "trajectories that stay in the {cells} grid cells the training bags visited least",
    "rl": "the last {keep} of {episodes} episodes of an oracle DoubleDQN agent",
}
#: Lunar Lander's trajectory families.
LUNAR_FAMILIES: dict[str, str] = {
    "test": "the test split's scripted-pilot bags (in distribution)",
    "random": "episodes of uniformly random actions in [-1, 1]² (no pilot)",
    "rare": "episodes whose pilot holds the centre of one of the {cells} position cells a "
    "lander can hold that the training bags visited least (throttle noise {noise})",
    "rl": "the last {keep} of {episodes} episodes of an oracle SAC agent",
}
CSV_FIELDS = (
    "task",
    "family",
    "n",
    "mean_return_std",
    "mean_reward_std",
    "mean_abs_return_error",
    "return_mse",
    "reward_mse",
    "mean_true_return",
    "spearman_return",
    "spearman_reward",
    "auroc_return_std",
    "auroc_mean_reward_std",
)

Progress = Callable[[str], None]


def _quiet(message: str) -> None:
    pass


# -- where an ensemble comes from --------------------------------------------------------------
@dataclass(frozen=True)
class EnsembleSource:
    """An ensemble to study and where it came from: a shipped checkpoint, or the runs."""

    model: Any  # EnsembleRewardModel (typed loosely: torch loads lazily)
    description: str
    split_seed: int
    recorded: list[dict[str, Any]]  # each member's recorded metrics (its run's metrics.json)


def _versions(folder: Path) -> list[Path]:
    found = [p for p in folder.glob("v*.safetensors") if p.stem[1:].isdigit()]
    return sorted(found, key=lambda p: int(p.stem[1:]))


def find_ensemble(
    task: str, *, checkpoints: Path, runs: Path, members: int = 5, arch: str = "csc"
) -> EnsembleSource | None:
    """The task's ensemble: the highest version of ``checkpoints/<task>-ens-<arch>``, else
    the ``members`` runs ``runs/<task>/<arch>/r00…`` as one; ``None`` when neither is there.

    Raises ``ValueError`` when the members were not trained on one shared split (their test
    splits would differ, and no one test split would be unseen by all).
    """
    from spectator.models import EnsembleRewardModel, load_checkpoint
    from spectator.training.ensembles import ensemble_from_runs, repeat_folders

    versions = _versions(checkpoints / f"{task}-ens-{arch}")
    if versions:
        checkpoint = load_checkpoint(versions[-1])
        model = checkpoint.model
        if not isinstance(model, EnsembleRewardModel):
            raise ValueError(f"{versions[-1]} is not an ensemble")
        recorded = list(checkpoint.metadata.get("member_metrics", []))
        description = f"{versions[-1]} ({len(model.members)} members)"
    else:
        folders = repeat_folders(runs / task / arch, range(members))
        if not all((f / "model.safetensors").exists() for f in folders):
            return None
        model = ensemble_from_runs(folders)
        recorded = [
            json.loads((f / "metrics.json").read_text()) if (f / "metrics.json").exists() else {}
            for f in folders
        ]
        for record, folder in zip(recorded, folders, strict=True):
            record.setdefault("run", str(folder))
        description = f"{runs / task / arch}/r00…r{members - 1:02d} ({members} members)"
    seeds = {r.get("split_seed", r.get("repeat")) for r in recorded}
    if len(seeds) > 1:
        raise ValueError(
            f"the {task} ensemble's members were trained on different splits ({sorted(seeds)}): "
            "the study needs one test split that no member saw"
        )
    seed = seeds.pop() if seeds else None
    return EnsembleSource(model.eval(), description, 0 if seed is None else int(seed), recorded)


# -- scoring ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Scored:
    """One family's trajectories scored by the ensemble and by the oracle."""

    return_std: NDArray[np.float64]  # n
    abs_return_error: NDArray[np.float64]  # n
    reward_std: NDArray[np.float64]  # steps, pooled over trajectories
    abs_reward_error: NDArray[np.float64]  # steps
    step_owner: NDArray[np.int64]  # steps: which trajectory each step belongs to
    mean_reward_std: NDArray[np.float64]  # n: each trajectory's mean per-step std
    true_returns: NDArray[np.float64]  # n
    pred_returns: NDArray[np.float64]  # n


def _score(
    ensemble: Any,
    trajectories: Sequence[NDArray[np.float32]],
    true_rewards: Sequence[NDArray[np.floating]],
    *,
    batch: int = 256,
) -> _Scored:
    predictions = []
    for start in range(0, len(trajectories), batch):
        predictions += ensemble.predict_with_std(list(trajectories[start : start + batch]))
    scale = float(ensemble.config.label_scale)
    true_r = [np.asarray(r, dtype=np.float64) / scale for r in true_rewards]
    pred_ret = np.array([float(p.returns) for p in predictions]) / scale
    true_ret = np.array([float(r.sum()) for r in true_r])
    reward_err = [np.abs(p.rewards.astype(np.float64) / scale - r) for p, r in zip(
        predictions, true_r, strict=True
    )]  # fmt: skip
    reward_std = [p.reward_std.astype(np.float64) / scale for p in predictions]
    return _Scored(
        return_std=np.array([float(p.return_std) for p in predictions]) / scale,
        abs_return_error=np.abs(pred_ret - true_ret),
        reward_std=np.concatenate(reward_std),
        abs_reward_error=np.concatenate(reward_err),
        step_owner=np.concatenate([np.full(len(s), i) for i, s in enumerate(reward_std)]),
        mean_reward_std=np.array([float(s.mean()) for s in reward_std]),
        true_returns=true_ret,
        pred_returns=pred_ret,
    )


def _family_figures(
    scored: _Scored, test: _Scored | None, *, seed: int, n_boot: int
) -> dict[str, Any]:
    rho_return = spearman(scored.return_std, scored.abs_return_error)
    rho_reward = spearman(scored.reward_std, scored.abs_reward_error)
    figures: dict[str, Any] = {
        "n": len(scored.return_std),
        "steps": len(scored.reward_std),
        "mean_return_std": float(scored.return_std.mean()),
        "median_return_std": float(np.median(scored.return_std)),
        "distinct_return_std": len(np.unique(_sample(scored.return_std))),
        "distinct_pred_return": len(np.unique(_sample(scored.pred_returns))),
        "mean_reward_std": float(scored.reward_std.mean()),
        "mean_abs_return_error": float(scored.abs_return_error.mean()),
        "return_mse": float((scored.abs_return_error**2).mean()),
        "reward_mse": float((scored.abs_reward_error**2).mean()),
        "mean_abs_reward_error": float(scored.abs_reward_error.mean()),
        "mean_true_return": float(scored.true_returns.mean()),
        "mean_pred_return": float(scored.pred_returns.mean()),
        "spearman_return": rho_return,
        "spearman_return_ci95": spearman_ci(
            scored.return_std, scored.abs_return_error, n_boot=n_boot, seed=seed
        ),
        "spearman_reward": rho_reward,
        "spearman_reward_ci95": spearman_ci(
            scored.reward_std,
            scored.abs_reward_error,
            groups=scored.step_owner,
            n_boot=max(n_boot // 5, 20),
            seed=seed,
        ),
    }
    if test is not None:
        figures.update(
            auroc_return_std=auroc(scored.return_std, test.return_std),
            auroc_mean_reward_std=auroc(scored.mean_reward_std, test.mean_reward_std),
            std_ratio=figures["mean_return_std"] / max(float(test.return_std.mean()), 1e-12),
            error_ratio=figures["mean_abs_return_error"]
            / max(float(test.abs_return_error.mean()), 1e-12),
        )
    return figures


def _sample(values: NDArray[np.float64]) -> list[float]:
    return [float(f"{v:.5g}") for v in values]


def _accuracy(ensemble: Any, test_bags: Any, recorded: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Each member's, the median member's and the ensemble mean's test MSEs (label-scaled)."""
    from spectator.training.metrics import evaluate_bags

    def mse(model: Any) -> tuple[float, float]:
        m = evaluate_bags(model, test_bags)
        assert m.reward_mse is not None  # the bags carry true rewards (checked by the caller)
        return m.return_mse, m.reward_mse

    members: list[dict[str, Any]] = []
    rewards: list[float] = []
    returns: list[float] = []
    for k, member in enumerate(ensemble.members):
        return_mse, reward_mse = mse(member)
        rewards.append(reward_mse)
        returns.append(return_mse)
        record = recorded[k] if k < len(recorded) else {}
        members.append(
            {
                "member": k,
                "run": record.get("run"),
                "test_return_mse": return_mse,
                "test_reward_mse": reward_mse,
                "recorded_test_reward_mse": record.get("test_reward_mse"),
            }
        )
    return_mse, reward_mse = mse(ensemble)
    median_reward, median_return = float(np.median(rewards)), float(np.median(returns))
    return {
        "members": members,
        "ensemble": {"test_return_mse": return_mse, "test_reward_mse": reward_mse},
        "median_member": {"test_return_mse": median_return, "test_reward_mse": median_reward},
        "best_member": {"test_return_mse": min(returns), "test_reward_mse": min(rewards)},
        "ensemble_at_least_median_reward": reward_mse <= median_reward,
        "ensemble_at_least_median_return": return_mse <= median_return,
    }


def _visit_record(
    histogram: NDArray[np.integer], rare: Sequence[tuple[int, int]], bins: int
) -> dict[str, Any]:
    """The visit grid's figures as the page shows them."""
    visited = histogram.ravel()
    return {
        "bins": bins,
        "rare_cells": [list(c) for c in rare],
        "rare_cell_visits": [int(histogram[c]) for c in rare],
        "median_cell_visits": float(np.median(visited)),
        "zero_cells": int((visited == 0).sum()),
        "train_steps": int(visited.sum()),
    }


def _lunar_visit_record(
    grid: PositionGrid,
    histogram: NDArray[np.integer],
    holdable: NDArray[np.bool_],
    rare: Sequence[tuple[int, int]],
    families: dict[str, Sequence[NDArray[np.float32]]],
    hold_noise: float,
) -> dict[str, Any]:
    """Lunar Lander's position grid as the page shows it: the 2D record, with the grid's
    range, which cells could be held, how much of its episodes the holding pilot spent in
    its cell, and, per family, how often its steps were where the training bags were."""
    own = [grid.contains(rare[k % len(rare)], e[:, :2]) for k, e in enumerate(families["rare"])]
    first = [int(np.argmax(inside)) for inside in own if inside.any()]  # step it got there
    counts = np.asarray(histogram)[holdable]
    steps = {}
    for name, episodes in families.items():
        visits = grid.visits_at(histogram, np.concatenate([e[:, :2] for e in episodes]))
        steps[name] = {
            "never_visited_fraction": float((visits == 0).mean()),
            "median_cell_visits": float(np.median(visits)),
        }
    return {
        **_visit_record(histogram, rare, grid.bins),
        **grid.as_dict(),
        "range_from": "the training bags' (x, y): min to max",
        "holdable_rule": "cells whose lower edge is at or above the highest ground",
        "holdable_floor": GROUND_CEILING,
        "holdable_cells": int(holdable.sum()),
        "holdable_zero_cells": int((counts == 0).sum()),
        "holdable_median_cell_visits": float(np.median(counts)),
        "rare_cell_centres": [list(grid.centre(c)) for c in rare],
        "hold_noise": hold_noise,
        "held_in_cell_fraction": float(np.mean([inside.mean() for inside in own])),
        "held_reached": len(first),
        "held_episodes": len(own),
        "held_median_steps_to_cell": float(np.median(first)) if first else None,
        "family_steps": steps,
    }


def study_task(
    task: str,
    ensemble: Any,
    bags: Any,
    *,
    split_seed: int = 0,
    source: str = "",
    recorded: Sequence[dict[str, Any]] = (),
    episodes: int = 300,
    epsilon: float = 0.1,
    bins: int = 20,
    cells: int = 8,
    hold_noise: float = HOLD_NOISE,
    rl: Any = None,
    rl_skipped: str | None = None,
    seed: int = 0,
    n_boot: int = 1000,
    progress: Progress = _quiet,
) -> dict[str, Any]:
    """Every figure of the study for one task, as a JSON-ready dict.

    Args:
        task: a 2D task (``timer``, ``moving``, ``key``, ``charger``), or ``lunar_lander``
            (its families: :data:`LUNAR_FAMILIES`; its grid is over the training bags'
            ``(x, y)``, and only cells above the highest ground are held).
        ensemble: an :class:`~spectator.models.EnsembleRewardModel` of the task.
        bags: the task's whole dataset (:class:`~spectator.training.bags.Bags`, true
            rewards included); split with ``split_seed`` as the members were.
        source: where the ensemble came from (recorded as it is).
        recorded: each member's recorded metrics (shown beside the recomputed ones).
        episodes: trajectories in each generated family (``goal``, ``rare``; Lunar Lander:
            ``random``, ``rare``).
        epsilon: the goal-directed policy's chance of a random action (2D).
        bins, cells: the visit grid (``bins`` × ``bins``) and how many of its least-visited
            cells the ``rare`` family stays in.
        hold_noise: Lunar Lander: the hold pilot's throttle noise (standard deviation).
        rl: an :class:`~experiments.uncertainty.rl_episodes.RLEpisodes` (the ``rl``
            family), or ``None`` with the reason in ``rl_skipped``.
    """
    from spectator.tasks.registry import make_oracle
    from spectator.training.datasets import split_indices

    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    oracle = make_oracle(task)
    train_idx, _, test_idx = split_indices(len(bags), split_seed)
    train_bags, test_bags = bags.subset(train_idx), bags.subset(test_idx)
    if test_bags.rewards is None:
        raise ValueError(f"the {task} dataset has no true per-step rewards to score against")

    progress(f"{task}: accuracy of {len(ensemble.members)} members on {len(test_bags)} test bags")
    accuracy = _accuracy(ensemble, test_bags, recorded)

    test_traj = [o[:n] for o, n in zip(test_bags.observations, test_bags.lengths, strict=True)]
    test_rewards = [r[:n] for r, n in zip(test_bags.rewards, test_bags.lengths, strict=True)]
    scored: dict[str, _Scored] = {"test": _score(ensemble, test_traj, test_rewards)}
    nav = task in NAV_TASKS  # the generated families and the visit grid are 2D
    lunar = task == LUNAR_TASK  # its own families (lunar_families)
    descriptions = {"test": LUNAR_FAMILIES["test"] if lunar else FAMILIES["test"]}

    def generated(name: str, states: NDArray[np.float32], description: str) -> None:
        trace = oracle.run_batch(states)
        scored[name] = _score(ensemble, list(states), list(trace.rewards))
        descriptions[name] = description

    def flown(name: str, episodes_: Sequence[NDArray[np.float32]], description: str) -> None:
        # Episodes of different lengths: the oracle scores them zero-padded, each to its length.
        lengths = np.array([len(e) for e in episodes_], dtype=np.int64)
        padded = np.zeros((len(episodes_), int(lengths.max()), oracle.obs_dim), np.float32)
        for k, e in enumerate(episodes_):
            padded[k, : len(e)] = e
        trace = oracle.run_batch(padded, lengths)
        rewards = [r[:n] for r, n in zip(trace.rewards, lengths, strict=True)]
        scored[name] = _score(ensemble, list(episodes_), rewards)
        descriptions[name] = description

    visits = None
    if nav:
        histogram = visit_histogram(train_bags.valid_steps(), bins)
        rare = rarest_cells(histogram, cells)
        visits = _visit_record(histogram, rare, bins)
    if task in GOAL_TASKS:
        progress(f"{task}: {episodes} goal-directed episodes")
        generated(
            "goal",
            goal_directed_episodes(task, episodes, rng, epsilon=epsilon),
            FAMILIES["goal"].format(epsilon=epsilon, policy=GOAL_TASKS[task]),
        )
    if nav:
        progress(f"{task}: {episodes} trajectories in the {cells} least-visited cells")
        generated(
            "rare",
            stay_in_cells(rare, episodes, rng, bins=bins),
            FAMILIES["rare"].format(cells=cells),
        )
    flights: dict[str, Sequence[NDArray[np.float32]]] = {"test": test_traj}  # Lunar Lander's
    if lunar:
        positions = train_bags.valid_steps()[:, :2]
        grid, histogram = position_histogram(positions, bins)
        holdable = holdable_cells(grid)
        rare = rarest_holdable_cells(histogram, holdable, cells)
        progress(f"{task}: {episodes} episodes of random actions")
        flights["random"] = random_action_episodes(episodes, rng)
        flown("random", flights["random"], LUNAR_FAMILIES["random"])
        progress(f"{task}: {episodes} episodes holding the {cells} least-visited cells")
        flights["rare"] = hold_cell_episodes(grid, rare, episodes, rng, noise_std=hold_noise)
        flown("rare", flights["rare"], LUNAR_FAMILIES["rare"].format(cells=cells, noise=hold_noise))
    rl_record: dict[str, Any] = {"skipped": rl_skipped or "not asked for"}
    if not nav and not lunar:
        rl_record = {"skipped": TEST_ONLY}
    elif rl is not None:
        if nav:
            generated(
                "rl",
                rl.states,
                FAMILIES["rl"].format(
                    keep=rl.record["episodes_kept"], episodes=rl.record["episodes_trained"]
                ),
            )
        else:
            flights["rl"] = rl.trajectories()
            flown(
                "rl",
                flights["rl"],
                LUNAR_FAMILIES["rl"].format(
                    keep=rl.record["episodes_kept"], episodes=rl.record["episodes_trained"]
                ),
            )
        rl_record = dict(rl.record)
    if lunar:
        visits = _lunar_visit_record(grid, histogram, holdable, rare, flights, hold_noise)

    progress(f"{task}: correlations and AUROCs")
    test = scored["test"]
    families = {
        name: {
            "description": descriptions[name],
            **_family_figures(s, None if name == "test" else test, seed=seed, n_boot=n_boot),
        }
        for name, s in scored.items()
    }
    pooled = {
        "families": list(scored),
        "spearman_return": spearman(
            np.concatenate([s.return_std for s in scored.values()]),
            np.concatenate([s.abs_return_error for s in scored.values()]),
        ),
        "spearman_reward": spearman(
            np.concatenate([s.reward_std for s in scored.values()]),
            np.concatenate([s.abs_reward_error for s in scored.values()]),
        ),
    }
    train_returns = np.asarray(train_bags.returns, dtype=np.float64)
    return {
        "task": task,
        "source": source,
        "members": len(ensemble.members),
        "arch": ensemble.arch,
        "label_scale": float(ensemble.config.label_scale),
        "split_seed": split_seed,
        "bags": {"train": len(train_bags), "test": len(test_bags)},
        "train_returns": {
            "min": float(train_returns.min()),
            "max": float(train_returns.max()),
            "mean": float(train_returns.mean()),
        },
        "accuracy": accuracy,
        "correlation": {
            "return": {
                "spearman": families["test"]["spearman_return"],
                "ci95": families["test"]["spearman_return_ci95"],
                "n": families["test"]["n"],
                "meets_target": (families["test"]["spearman_return"] or -1.0) >= 0.3,
            },
            "reward": {
                "spearman": families["test"]["spearman_reward"],
                "ci95": families["test"]["spearman_reward_ci95"],
                "n": families["test"]["steps"],
            },
        },
        "families": families,
        "pooled": pooled,
        "visits": visits,
        "goal_policy": {"epsilon": epsilon, "policy": GOAL_TASKS.get(task)},
        "rl": rl_record,
        "samples": {
            name: {
                "return_std": _sample(s.return_std),
                "abs_return_error": _sample(s.abs_return_error),
            }
            for name, s in scored.items()
        },
        "seed": seed,
        "seconds": round(time.perf_counter() - started, 1),
    }


# -- files ------------------------------------------------------------------------------------
def _cell(value: Any) -> Any:
    if value is None:
        return ""
    return f"{value:.6g}" if isinstance(value, float) else value


def write_summary_csv(out: Path) -> Path:
    """``out/summary.csv``: one row per (task, family) of every ``out/<task>.json``."""
    path = out / "summary.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for task in STUDY_TASKS:
            result_file = out / f"{task}.json"
            if not result_file.exists():
                continue
            result = json.loads(result_file.read_text())
            for family, figures in result["families"].items():
                row = {"task": task, "family": family}
                row.update({k: _cell(figures.get(k)) for k in CSV_FIELDS[2:]})
                writer.writerow(row)
    return path


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    tmp.replace(path)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.uncertainty",
        description="The ensembles' uncertainty study (docs/guide/uncertainty.md).",
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=list(NAV_TASKS),
        choices=STUDY_TASKS,
        help="default: the 2D tasks",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/uncertainty"))
    parser.add_argument("--runs", type=Path, default=Path("runs/ensembles"))
    parser.add_argument("--checkpoints", type=Path, default=Path("models/checkpoints"))
    parser.add_argument("--data", type=Path, default=Path("data"))
    parser.add_argument(
        "--members", type=int, default=5, help="runs to ensemble without a checkpoint"
    )
    parser.add_argument(
        "--episodes", type=int, default=300, help="trajectories per generated family"
    )
    parser.add_argument("--epsilon", type=float, default=0.1, help="2D goal-directed policy")
    parser.add_argument("--cells", type=int, default=8, help="least-visited cells to stay in")
    parser.add_argument(
        "--hold-noise",
        type=float,
        default=HOLD_NOISE,
        help="Lunar Lander: the cell-holding pilot's throttle noise (standard deviation)",
    )
    parser.add_argument(
        "--rl-tasks",
        nargs="*",
        default=list(STUDY_TASKS),
        choices=STUDY_TASKS,
        help="tasks to train an oracle agent on (default: every task studied)",
    )
    parser.add_argument("--rl-episodes", type=int, default=300, help="2D tasks (DoubleDQN)")
    parser.add_argument(
        "--lunar-rl-episodes",
        type=int,
        default=800,
        help="Lunar Lander (SAC); its return levels off over episodes 650-800 (runs/rl-lunar)",
    )
    parser.add_argument(
        "--lunar-rl-train-freq",
        type=int,
        default=LUNAR_TRAIN_FREQ,
        help="Lunar Lander: SAC updates once every this many steps (the paper's: 1)",
    )
    parser.add_argument("--rl-keep", type=int, default=50, help="late episodes kept")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-boot", type=int, default=1000)
    args = parser.parse_args(argv)

    import torch

    from experiments.uncertainty.rl_episodes import oracle_agent_episodes
    from spectator.training.runs import dataset_bags

    torch.set_num_threads(1)
    given = list(sys.argv[1:] if argv is None else argv)
    command = " ".join(["python -m experiments.uncertainty", *map(shlex.quote, given)])
    missing = []
    for task in args.tasks:
        found = find_ensemble(
            task, checkpoints=args.checkpoints, runs=args.runs, members=args.members
        )
        if found is None:
            print(f"{task}: skipped: no {task}-ens-csc checkpoint and no runs under {args.runs}")
            missing.append(task)
            continue
        print(f"{task}: ensemble {found.description}, split seed {found.split_seed}", flush=True)
        bags, _ = dataset_bags(args.data / f"{task}.npz")
        rl, rl_skipped = None, None
        if task in args.rl_tasks:
            lunar = task == LUNAR_TASK
            agent = "SAC" if lunar else "DoubleDQN"
            rl_episodes = args.lunar_rl_episodes if lunar else args.rl_episodes
            print(f"{task}: oracle {agent} agent, {rl_episodes} episodes", flush=True)

            def tick(n: int, oracle_return: float, task: str = task) -> None:
                if n % 25 == 0:
                    print(f"{task}: agent episode {n}, oracle return {oracle_return:.1f}",
                          flush=True)  # fmt: skip

            rl = oracle_agent_episodes(
                task,
                episodes=rl_episodes,
                keep=args.rl_keep,
                seed=args.seed,
                train_freq=args.lunar_rl_train_freq,
                cache=args.out / "rl",
                on_episode=tick,
            )
        else:
            rl_skipped = "no RL agent trained for this task (--rl-tasks)"
        result = study_task(
            task,
            found.model,
            bags,
            split_seed=found.split_seed,
            source=found.description,
            recorded=found.recorded,
            episodes=args.episodes,
            epsilon=args.epsilon,
            cells=args.cells,
            hold_noise=args.hold_noise,
            rl=rl,
            rl_skipped=rl_skipped,
            seed=args.seed,
            n_boot=args.n_boot,
            progress=lambda m: print(m, flush=True),
        )
        result["command"] = command
        _write_json(args.out / f"{task}.json", result)
        corr = result["correlation"]["return"]["spearman"]
        acc = result["accuracy"]
        print(
            f"{task}: reward MSE ensemble {acc['ensemble']['test_reward_mse']:.4g}, median "
            f"member {acc['median_member']['test_reward_mse']:.4g}; Spearman(return_std, "
            f"|return error|) {corr if corr is None else round(corr, 3)} → "
            f"{args.out / f'{task}.json'} ({result['seconds']} s)",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"wrote {write_summary_csv(args.out)}")
    if missing:
        print(f"missing: {', '.join(missing)}")
    print("next: python -m experiments.uncertainty.report")
