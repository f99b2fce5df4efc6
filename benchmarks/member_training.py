"""Members trained together against one member alone: wall time per epoch, same run.

Run: ``python -m benchmarks.member_training [--task key] [--members 1 5 10] [--epochs 3]
[--out docs/benchmarks.md]``. Needs ``data/<task>.npz`` (``spectator data generate <task>``).

For each K in ``--members``, K CSC members at the task's recipe (``recipe_for(task, "csc")``,
early stopping off so every member runs every epoch) train ``--epochs`` epochs with
:func:`spectator.training.member_training.train_members` on the repeat-0 split; the baseline
is one member trained alone with :func:`spectator.training.mil_training.train_model` the same
number of epochs, measured in the same run, first and last (the mean of the two). The figure
is the wall time per epoch (validation included) and its ratio to the baseline; issue 20's
target is at most 2.5× for ten members. Torch uses one thread.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import torch

from benchmarks.report import machine_line, markdown_table, write_section
from spectator.models import build_model
from spectator.tasks.registry import get_task
from spectator.training.datasets import split_indices
from spectator.training.member_training import member_configs, train_members
from spectator.training.mil_training import TrainConfig, train_model
from spectator.training.recipes import recipe_for
from spectator.training.runs import _model_config, dataset_bags

TARGET = 2.5  # ten members together, at most this many times one member alone


def _alone(task: str, recipe: TrainConfig, epochs: int) -> float:
    bags, _ = dataset_bags(Path(f"data/{task}.npz"))
    train_idx, val_idx, _ = split_indices(len(bags), seed=0)
    train, val = bags.subset(train_idx), bags.subset(val_idx)
    config = _model_config("csc", get_task(task), train)
    torch.manual_seed(0)
    model = build_model(config)
    start = time.perf_counter()
    train_model(model, train, val, replace(recipe, seed=0))
    return (time.perf_counter() - start) / epochs


def _together(task: str, recipe: TrainConfig, epochs: int, k: int) -> float:
    bags, _ = dataset_bags(Path(f"data/{task}.npz"))
    train_idx, val_idx, _ = split_indices(len(bags), seed=0)
    train, val = bags.subset(train_idx), bags.subset(val_idx)
    config = _model_config("csc", get_task(task), train)
    models = []
    for seed in range(k):
        torch.manual_seed(seed)
        models.append(build_model(config))
    start = time.perf_counter()
    train_members(models, [train] * k, [val] * k, member_configs(recipe, range(k)))
    return (time.perf_counter() - start) / epochs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="key")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 5, 10])
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()
    recipe = replace(recipe_for(args.task, "csc"), max_epochs=args.epochs, patience=10**6)
    first = _alone(args.task, recipe, args.epochs)
    together = {k: _together(args.task, recipe, args.epochs, k) for k in args.members}
    last = _alone(args.task, recipe, args.epochs)
    alone = (first + last) / 2
    rows = [["1 alone (`train_model`)", f"{alone:.2f} ({first:.2f}, {last:.2f})", "1.00", "1.00"]]
    for k, seconds in together.items():
        rows.append([f"{k} together", f"{seconds:.2f}", f"{seconds / alone:.2f}",
                     f"{seconds / alone / k:.2f}"])  # fmt: skip
    verdict = ""
    if 10 in together:
        ratio = together[10] / alone
        verdict = (
            f"\nTen members together: {ratio:.2f}× one alone (target ≤ {TARGET}×: "
            f"{'met' if ratio <= TARGET else 'missed'}).\n"
        )
    body = (
        f"## Members trained together (`python -m benchmarks.member_training --task {args.task}`)"
        f"\n\n{machine_line(load)}\n\n"
        f"{args.task} CSC at its recipe (batch {recipe.batch_size}), {args.epochs} epochs each,"
        " early stopping off, repeat-0 split, one torch thread; seconds per epoch (validation"
        " included). The alone baseline ran first and last; the figure is their mean.\n\n"
        + markdown_table(["members", "s / epoch", "× one alone", "× one alone, per member"], rows)
        + verdict
    )
    print(body)
    write_section(f"member_training_{args.task}", body, args.out)


if __name__ == "__main__":
    main()
