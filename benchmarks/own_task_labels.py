"""How many return labels the walkthrough's task needs: the lake "fetch the key"
(experiments/own_task/fetch.py) trained from 30 to 1,600 labelled episodes.

Run: ``python -m benchmarks.own_task_labels [--sizes 30 50 100 200 400 800 1600] [--seeds 0 1 2]
[--arch csc] [--out docs/benchmarks.md] [--json runs/own_task/lake/labels.json]``.

For each label count N and seed s, N episodes of the scripted collector
(:func:`experiments.own_task.collect.collect` with seed ``1000 + s``, so never the held-out
ones) are written as task ``lake`` (D = 2, features ``row``, ``col``) with their return labels
into a fresh SQLite label store, through the ``spectator.labelstore`` tables
(:func:`benchmarks.label_recipe.write_store`; episode ids ``ep-0`` … ``ep-{N-1}``, so the
80/10/10 split by sha256(episode_id) is the same for every seed of one N, and a larger N's
split contains a smaller one's). Each store is trained exactly as ``spectator train --task lake
--model csc --labels URL --seed s`` does (:func:`~spectator.training.label_runs.load_label_data`,
:func:`~spectator.training.label_runs.label_model_config`, the user-task recipe of
:func:`~spectator.training.recipes.recipe_for` for the number of training bags,
:func:`~spectator.training.runs.train_run`), on one torch thread; a store the trainer refuses
(too few labels, an empty split) is recorded as refused with its one-line message. The wall
seconds of ``train_run`` are the training time.

Each model is scored on 2,000 held-out episodes (``collect(2000, seed=999)``) against their
true per-step rewards: the reward MSE pooled over steps
(:func:`spectator.training.metrics.evaluate_bags`) and the return MSE. The yardstick is the
best memoryless predictor, ``E[r | current square]``, fitted on the held-out episodes' own true
per-step rewards and scored on them: the least any predictor that sees only the current
square can score there (fitting it on the N training episodes' true rewards would use
per-step labels the reward model never sees, and could only score worse on the held-out
episodes). The reward is 1 at home once the key was fetched, so that predictor pays the
variance of "fetched yet?" over the home steps. A model at ≤ ¼ of its MSE has learnt memory.

The section between ``<!-- BEGIN own_task_labels -->`` and ``<!-- END own_task_labels -->`` of
``--out`` gets a table per N and the smallest N at which every seed (and, separately, the
median over seeds) reaches ≤ ¼ of the memoryless MSE. Every run's figures go to ``--json``,
written after each run; a rerun skips the (N, seed) runs it already holds with the same
settings, so an interrupted benchmark resumes.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.label_recipe import held_out_bags, write_store
from benchmarks.report import BENCHMARKS_MD, machine_line, markdown_table, write_section
from experiments.own_task.collect import Episode, collect
from experiments.own_task.fetch import OBS_NAMES, SIZE
from spectator.models import load_checkpoint
from spectator.training.bags import Bags
from spectator.training.label_runs import (
    LabelTrainingError,
    label_model_config,
    load_label_data,
)
from spectator.training.metrics import evaluate_bags
from spectator.training.recipes import recipe_for
from spectator.training.runs import RunData, RunSpec, train_run

__all__ = [
    "SECTION",
    "memoryless_mse",
    "run_benchmark",
    "section_text",
    "square_index",
    "train_one",
]

TASK = "lake"
SECTION = "own_task_labels"
HEADING = "## Labels needed for your own task (python -m benchmarks.own_task_labels)"
SIZES = [30, 50, 100, 200, 400, 800, 1600]
SEEDS = [0, 1, 2]
HELD_OUT = 2000
HELD_OUT_SEED = 999
DATA_SEED = 1000  # the N training episodes of seed s: collect(N, seed=DATA_SEED + s)
TARGET = 0.25  # "learnt memory": per-step MSE at most this fraction of the memoryless one
JSON_PATH = Path("runs/own_task/lake/labels.json")


def _pairs(episodes: Sequence[Episode]) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(e.observations, e.rewards.astype(np.float32)) for e in episodes]


def square_index(observations: np.ndarray) -> np.ndarray:
    """The square ``row * 4 + col`` of each ``(row / 3, col / 3)`` observation (..., 2)."""
    cells = np.rint(np.asarray(observations, np.float64)[..., :2] * (SIZE - 1)).astype(np.int64)
    return cells[..., 0] * SIZE + cells[..., 1]


def memoryless_mse(bags: Bags) -> float:
    """Per-step MSE on ``bags`` of ``E[r | current square]`` fitted on ``bags``' own true
    rewards (the best a predictor of the current square alone can do on them)."""
    assert bags.rewards is not None
    mask = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
    squares = square_index(bags.observations)[mask]
    rewards = bags.rewards[mask].astype(np.float64)
    counts = np.bincount(squares, minlength=SIZE * SIZE)
    sums = np.bincount(squares, weights=rewards, minlength=SIZE * SIZE)
    means = sums / np.maximum(counts, 1)
    return float(np.mean((rewards - means[squares]) ** 2))


def train_one(
    size: int,
    seed: int,
    arch: str,
    held_out: Bags,
    work: Path,
    max_epochs: int | None = None,
) -> dict[str, Any]:
    """Trains on ``size`` labelled episodes of seed ``seed`` as ``spectator train --labels``
    does and scores the model on ``held_out``: one run's figures (``status`` ``ok`` or
    ``refused``)."""
    url = f"sqlite:///{work / f'labels-{size}-{seed}.sqlite'}"
    write_store(url, _pairs(list(collect(size, seed=DATA_SEED + seed))), TASK, OBS_NAMES)
    entry: dict[str, Any] = {"labels": size, "seed": seed}
    try:
        data = load_label_data(url, TASK)
    except LabelTrainingError as exc:
        return {**entry, "status": "refused", "error": str(exc).splitlines()[0]}
    config = label_model_config(data.task, arch, data.train)  # type: ignore[arg-type]
    recipe = recipe_for(
        TASK, arch, labels=len(data.train), seed=seed, max_epochs=max_epochs, threads=1
    )
    run = RunData(data.train, data.val, data.test, config, data.store, data.record())
    runs = work / f"runs-{size}-{seed}"
    spec = RunSpec(TASK, arch, 0, Path(), runs, recipe)  # type: ignore[arg-type]
    start = time.perf_counter()
    metrics = train_run(spec, data=run)
    seconds = time.perf_counter() - start
    model = load_checkpoint(runs / TASK / arch / "r00" / "model.safetensors")
    scored = evaluate_bags(model.model, held_out)
    assert scored.reward_mse is not None
    return {
        **entry,
        "status": "ok",
        "split": data.sizes(),
        "batch_size": recipe.batch_size,
        "max_epochs": recipe.max_epochs,
        "best_epoch": metrics["best_epoch"],
        "epochs_run": metrics["epochs_run"],
        "wall_seconds": round(seconds, 2),
        "train_seconds": metrics["train_seconds"],
        "val_return_mse": metrics["val_return_mse"],
        "test_return_mse": metrics["test_return_mse"],
        "held_out_reward_mse": scored.reward_mse,
        "held_out_return_mse": scored.return_mse,
    }


def _g(value: float) -> str:
    return f"{value:.2g}"


def _spread(values: list[float]) -> str:
    if len(values) == 1:
        return _g(values[0])
    return f"{_g(statistics.median(values))} ({_g(min(values))}–{_g(max(values))})"


def _smallest(sizes: list[int], passes: dict[int, bool]) -> str:
    tried = [n for n in sizes if n in passes]
    first = next((n for n in tried if passes[n]), None)
    if first is None:
        return "none of the sizes tried"
    later = [n for n in tried if n > first and not passes[n]]
    return f"N = {first:,}" + (f" (but not at N = {', '.join(map(str, later))})" if later else "")


def section_text(
    runs: list[dict[str, Any]],
    sizes: list[int],
    seeds: list[int],
    memoryless: float,
    return_variance: float,
    *,
    arch: str,
    held_out: int,
    machine: str,
    command: str,
) -> str:
    """The markdown section (heading, table, the smallest N line, machine, command)."""
    header = [
        "labels", "train/val/test", "batch", "held-out reward MSE, median (min–max)",
        "÷ memoryless", f"seeds ≤ {TARGET:g}×", "held-out return MSE", "seconds (median)",
        "best / epochs",
    ]  # fmt: skip
    rows, all_pass, median_pass = [], {}, {}
    for n in sizes:
        done = [r for r in runs if r["labels"] == n and r["seed"] in seeds]
        if not done:
            continue
        refused = [r for r in done if r["status"] == "refused"]
        ok = sorted((r for r in done if r["status"] == "ok"), key=lambda r: r["seed"])
        if refused and not ok:
            rows.append([f"{n:,}", "refused: " + refused[0]["error"], *[""] * 7])
            continue
        mse = [r["held_out_reward_mse"] for r in ok]
        ratio = [m / memoryless for m in mse]
        good = sum(q <= TARGET for q in ratio)
        if len(done) == len(seeds):
            all_pass[n] = not refused and good == len(seeds)
            median_pass[n] = statistics.median(ratio) <= TARGET
        split = ok[0]["split"]
        rows.append(
            [
                f"{n:,}",
                f"{split['train']}/{split['val']}/{split['test']}",
                str(ok[0]["batch_size"]),
                _spread(mse),
                _spread(ratio),
                f"{good}/{len(ok)}" + (f" ({len(refused)} refused)" if refused else ""),
                _spread([r["held_out_return_mse"] for r in ok]),
                f"{statistics.median(r['wall_seconds'] for r in ok):.0f}",
                ", ".join(f"{r['best_epoch']}/{r['epochs_run']}" for r in ok),
            ]
        )
    recipe = recipe_for(TASK, arch)
    limit = max((r["max_epochs"] for r in runs if r["status"] == "ok"), default=recipe.max_epochs)
    return (
        f"{HEADING}\n\n{machine}\n\n"
        f"`{command}`: the walkthrough's lake task (docs/your-own-task.md, "
        "experiments/own_task), N labelled episodes of the scripted collector "
        f"(`collect(N, seed=1000 + s)`, seeds {', '.join(map(str, seeds))}) in a fresh label "
        f"store each, trained as `spectator train --task lake --model {arch} --labels URL "
        f"--seed s` does (user-task recipe: lr {recipe.lr:g}, at most {limit} epochs, patience "
        f"{recipe.patience}, batch from the training bags; split 80/10/10 by "
        "sha256(episode_id), one torch thread). Scored on "
        f"{held_out:,} held-out episodes (`collect({held_out}, seed=999)`, return variance "
        f"{return_variance:,.0f}) against their true per-step rewards. Memoryless: the best "
        "predictor of the current square alone, E[r | square] fitted on the held-out "
        f"episodes' own rewards, per-step MSE {memoryless:.3g}; ÷ memoryless is the model's "
        f"reward MSE over that. Seconds: the wall time of training.\n\n"
        + markdown_table(header, rows)
        + f"\nSmallest N at which every seed reaches ≤ ¼ of the memoryless MSE: "
        f"{_smallest(sizes, all_pass)}; at which the median over seeds does: "
        f"{_smallest(sizes, median_pass)}.\n"
    )


def _same(run: dict[str, Any], size: int, seed: int, settings: dict[str, Any]) -> bool:
    return run["labels"] == size and run["seed"] == seed and run.get("settings") == settings


def _load(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    runs: list[dict[str, Any]] = json.loads(path.read_text()).get("runs", [])
    return runs


def _save(path: Path, runs: list[dict[str, Any]], extra: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps({**extra, "runs": runs}, indent=1) + "\n")
    tmp.replace(path)


def run_benchmark(
    sizes: Sequence[int] = SIZES,
    seeds: Sequence[int] = SEEDS,
    arch: str = "csc",
    out: Path | None = BENCHMARKS_MD,
    json_path: Path = JSON_PATH,
    *,
    held_out_n: int = HELD_OUT,
    max_epochs: int | None = None,
    command: str = "python -m benchmarks.own_task_labels",
    log: Callable[[str], None] = print,
) -> str:
    """Trains the missing (N, seed) runs, writes ``json_path`` after each and the section to
    ``out`` (unless ``None``); returns the section. ``held_out_n`` and ``max_epochs`` (an
    override of the recipe's epoch limit) make it small enough for a test."""
    torch.set_num_threads(1)
    load_at_start = os.getloadavg()
    held_out = held_out_bags(_pairs(list(collect(held_out_n, seed=HELD_OUT_SEED))))
    memoryless = memoryless_mse(held_out)
    variance = float(np.var(held_out.returns))
    settings = {
        "task": TASK,
        "arch": arch,
        "held_out": [held_out_n, HELD_OUT_SEED],
        "data_seed": f"{DATA_SEED} + seed",
        "max_epochs_override": max_epochs,
    }
    extra = {
        "settings": settings,
        "memoryless_reward_mse": memoryless,
        "held_out_return_variance": variance,
    }
    runs, machine = _load(json_path), None
    log(f"held out: {held_out_n} episodes, memoryless per-step MSE {memoryless:.4g}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            for seed in seeds:
                if any(_same(r, n, seed, settings) for r in runs):
                    log(f"N={n} seed={seed}: in {json_path} already, skipped")
                    continue
                entry = {**train_one(n, seed, arch, held_out, Path(tmp), max_epochs)}
                entry["settings"] = settings
                runs.append(entry)
                machine = extra["machine"] = machine_line(load_at_start)
                _save(json_path, runs, extra)
                if entry["status"] == "refused":
                    log(f"N={n} seed={seed}: refused: {entry['error']}")
                else:
                    log(
                        f"N={n} seed={seed}: split {entry['split']}, batch {entry['batch_size']}, "
                        f"best {entry['best_epoch']}/{entry['epochs_run']} epochs, "
                        f"{entry['wall_seconds']:.0f} s; held-out reward MSE "
                        f"{entry['held_out_reward_mse']:.3g} "
                        f"({entry['held_out_reward_mse'] / memoryless:.3g} × memoryless), "
                        f"return MSE {entry['held_out_return_mse']:.3g}"
                    )
    if machine is None:  # nothing trained now: the machine of the runs, if recorded
        stored = json.loads(json_path.read_text()) if json_path.exists() else {}
        machine = stored.get("machine") or machine_line(load_at_start)
        extra["machine"] = machine
    _save(json_path, runs, extra)
    mine = [r for r in runs if r.get("settings") == settings]
    text = section_text(
        mine,
        list(sizes),
        list(seeds),
        memoryless,
        variance,
        arch=arch,
        held_out=held_out_n,
        machine=machine,
        command=command,
    )
    if out is not None:
        write_section(SECTION, text, out)
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=SIZES)
    parser.add_argument("--seeds", type=int, nargs="+", default=SEEDS)
    parser.add_argument("--arch", default="csc")
    parser.add_argument("--out", type=Path, default=BENCHMARKS_MD)
    parser.add_argument("--json", type=Path, default=JSON_PATH)
    args = parser.parse_args(argv)
    command = "python -m benchmarks.own_task_labels"
    if args.sizes != SIZES:
        command += " --sizes " + " ".join(map(str, args.sizes))
    if args.seeds != SEEDS:
        command += " --seeds " + " ".join(map(str, args.seeds))
    if args.arch != "csc":
        command += f" --arch {shlex.quote(args.arch)}"
    text = run_benchmark(args.sizes, args.seeds, args.arch, args.out, args.json, command=command)
    print(text)


if __name__ == "__main__":
    main()
