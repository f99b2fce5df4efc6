"""How the default recipe of a user task trains as labels grow: a toy counting task at 300, 1,000
and 3,000 labels.

Run: ``python -m benchmarks.label_recipe [--sizes 300 1000 3000] [--seeds 0 1] [--arch csc]
[--out FILE.md]``. Prints a markdown table (and writes it to ``--out``). To try a variant of the
recipe, ``--set FIELD=VALUE`` overrides a field of it (``--set lr=0.01 --set batch_size=64``)
and ``--dropout P`` the model's dropout; the table's heading says what was changed.

The task ("counting", D = 3): a flag feature is 1 on a step with probability 0.15 and 0
otherwise, two more features are N(0, 1) noise; the reward is 1 on every step after the first
flag (so the return counts the steps since the flag was first seen: memory is needed). Bags
have 5 to 20 steps. For each size the labelled episodes are written into a fresh SQLite label
database through the ``spectator.labelstore`` tables (a ``TASKS`` row, ``EPISODES`` and
``RETURNS``), and trained exactly as ``spectator train --task counting --labels URL`` does
(:func:`spectator.training.label_runs.load_label_data`, the sizing rule, ``recipe_for`` with
the number of training bags, ``train_run``). Each model is then scored on 2,000 held-out
episodes with their true per-step rewards: return MSE and reward MSE (pooled over steps),
beside the return variance (what predicting the mean return would score). Torch uses one
thread.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sqlalchemy import insert

from benchmarks.report import machine_line
from spectator.labelstore import (
    EPISODES,
    METADATA,
    RETURNS,
    TASKS,
    encode_observations,
    episode_digest,
    make_engine,
)
from spectator.models import load_checkpoint
from spectator.training.bags import Bags
from spectator.training.label_runs import label_model_config, load_label_data
from spectator.training.metrics import evaluate_bags
from spectator.training.recipes import recipe_for
from spectator.training.runs import RunData, RunSpec, train_run

TASK = "counting"
OBS_NAMES = ("flag", "noise_a", "noise_b")


def counting_episodes(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` episodes of the counting task: (observations (T, 3), rewards (T,))."""
    episodes = []
    for _ in range(n):
        steps = int(rng.integers(5, 21))
        x = rng.normal(size=(steps, 3)).astype(np.float32)
        x[:, 0] = (rng.random(steps) < 0.15).astype(np.float32)
        seen = np.cumsum(x[:, 0]) > 0
        rewards = np.zeros(steps, np.float32)
        rewards[1:] = seen[:-1]
        episodes.append((x, rewards))
    return episodes


def write_store(
    url: str,
    episodes: list[tuple[np.ndarray, np.ndarray]],
    task: str = TASK,
    obs_names: tuple[str, ...] = OBS_NAMES,
) -> None:
    """A fresh label store at ``url``: a ``TASKS`` row for ``task`` (D = ``len(obs_names)``)
    and episode ``ep-i`` of ``episodes`` with its return (the sum of its rewards)."""
    obs_dim = len(obs_names)
    engine = make_engine(url)
    METADATA.create_all(engine)
    now = time.time()
    with engine.begin() as conn:
        conn.execute(
            insert(TASKS).values(
                name=task, obs_dim=obs_dim, obs_names=json.dumps(obs_names), description=None,
                digest="0" * 64, created_at=now,
            )
        )  # fmt: skip
        for i, (x, rewards) in enumerate(episodes):
            conn.execute(
                insert(EPISODES).values(
                    episode_id=f"ep-{i}", task=task, source="benchmark", steps=len(x),
                    obs_dim=obs_dim, observations=encode_observations(x),
                    digest=episode_digest(task, x), session_id=None, created_at=now,
                )
            )  # fmt: skip
            conn.execute(
                insert(RETURNS).values(
                    episode_id=f"ep-{i}", task=task, return_value=float(rewards.sum()),
                    source="oracle", created_at=now,
                )
            )  # fmt: skip
    engine.dispose()


def held_out_bags(episodes: list[tuple[np.ndarray, np.ndarray]]) -> Bags:
    """``episodes`` (observations (T, D), rewards (T,)) as padded bags with their rewards."""
    lengths = np.array([len(x) for x, _ in episodes], np.int64)
    obs_dim = int(episodes[0][0].shape[1])
    x = np.zeros((len(episodes), int(lengths.max()), obs_dim), np.float32)
    r = np.zeros(x.shape[:2], np.float32)
    for i, (obs, rewards) in enumerate(episodes):
        x[i, : len(obs)], r[i, : len(obs)] = obs, rewards
    return Bags(x, lengths, r.sum(1), r)


def measure(
    size: int,
    seed: int,
    arch: str,
    held_out: Bags,
    work: Path,
    overrides: dict[str, Any],
    dropout: float | None,
) -> list[str]:
    url = f"sqlite:///{work / f'labels-{size}-{seed}.sqlite'}"
    write_store(url, counting_episodes(size, np.random.default_rng([size, seed])))
    data = load_label_data(url, TASK)
    config = label_model_config(data.task, arch, data.train)  # type: ignore[arg-type]
    if dropout is not None:
        config = replace(config, dropout=dropout)
    recipe = recipe_for(TASK, arch, labels=len(data.train), seed=seed, **overrides)
    run = RunData(data.train, data.val, data.test, config, data.store, data.record())
    runs = work / f"runs-{size}"
    spec = RunSpec(TASK, arch, seed, Path(), runs, recipe)  # type: ignore[arg-type]
    metrics = train_run(spec, data=run)
    model = load_checkpoint(runs / TASK / arch / f"r{seed:02d}" / "model.safetensors")
    scored = evaluate_bags(model.model, held_out)
    assert scored.reward_mse is not None
    sizes = data.sizes()
    return [
        str(size),
        str(seed),
        f"{sizes['train']}/{sizes['val']}/{sizes['test']}",
        str(recipe.batch_size),
        f"{metrics['best_epoch']} / {metrics['epochs_run']}",
        f"{metrics['train_seconds']:.0f}",
        f"{metrics['val_return_mse']:.2g}",
        f"{metrics['test_return_mse']:.2g}",
        f"{scored.return_mse:.2g}",
        f"{scored.reward_mse:.2g}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--arch", default="csc")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--dropout", type=float, default=None)
    args = parser.parse_args()
    overrides = {k: _value(v) for k, _, v in (item.partition("=") for item in args.set)}
    torch.set_num_threads(1)
    load_at_start = os.getloadavg()
    held_out = held_out_bags(counting_episodes(2000, np.random.default_rng(99)))
    variance = float(np.var(held_out.returns))
    header = [
        "labels", "seed", "train/val/test", "batch", "best / epochs", "seconds",
        "val return MSE", "test return MSE", "held-out return MSE", "held-out reward MSE",
    ]  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            for seed in args.seeds:
                rows.append(
                    measure(size, seed, args.arch, held_out, Path(tmp), overrides, args.dropout)
                )
                print(" | ".join(rows[-1]), flush=True)
    recipe = recipe_for(TASK, args.arch, **overrides)
    changed = [f"{k}={v}" for k, v in overrides.items()]
    if args.dropout is not None:
        changed.append(f"dropout={args.dropout:g}")
    variant = f"; variant: {', '.join(changed)}" if changed else ""
    table = "\n".join(
        [
            "| " + " | ".join(header) + " |",
            "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows),
        ]
    )
    text = (
        f"{machine_line(load_at_start)}\n\n"
        f"`python -m benchmarks.label_recipe` ({args.arch}; recipe lr {recipe.lr:g}, at most "
        f"{recipe.max_epochs} epochs, patience {recipe.patience}, cosine to "
        f"{recipe.min_lr_ratio:g} × lr; one torch thread{variant}). Held out: 2,000 episodes, "
        f"return variance {variance:.3f} (predicting the mean return scores that).\n\n{table}\n"
    )
    print(text)
    if args.out is not None:
        args.out.write_text(text)


def _value(text: str) -> Any:
    """``--set`` values: an int, else a float, else the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


if __name__ == "__main__":
    main()
