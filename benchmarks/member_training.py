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
import contextlib
import os
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import torch
from torch import nn

from benchmarks.report import machine_line, markdown_table, write_section
from spectator.models import ModelConfig, build_model, lstm_kernel
from spectator.tasks.registry import get_task
from spectator.training.datasets import split_indices
from spectator.training.member_training import member_configs, train_members
from spectator.training.mil_training import TrainConfig, train_model
from spectator.training.recipes import recipe_for
from spectator.training.runs import _model_config, dataset_bags

TARGET = 2.5  # ten members together, at most this many times one member alone


def _macs_per_step(config: ModelConfig) -> int:
    """Multiply-adds of one forward step of one member: its Linear layers and LSTM."""
    model = build_model(config)
    macs = sum(m.in_features * m.out_features for m in model.modules() if isinstance(m, nn.Linear))
    if model.uses_lstm:
        w_ih, w_hh, _, _ = model.lstm_weights()
        macs += w_ih.numel() + w_hh.numel()
    return macs


def _gemm_flops_per_s(k: int, rows: int, width: int) -> float:
    """This machine's batched-product rate (FLOP/s, one thread) at a members' layer shape:
    (k, rows, width) × (k, width, width // 2), forward and both backward products."""
    x = torch.randn(k, rows, width, requires_grad=True)
    w = torch.randn(k, width, width // 2, requires_grad=True)
    for _ in range(3):
        torch.bmm(x, w).sum().backward()
    n, start = 20, time.perf_counter()
    for _ in range(n):
        torch.bmm(x, w).sum().backward()
    seconds = (time.perf_counter() - start) / n
    return 3 * 2 * k * rows * width * (width // 2) / seconds


def _floor(task: str, recipe: TrainConfig, k: int) -> tuple[float, float]:
    """(GFLOP an epoch of k members, the seconds that arithmetic takes at the measured rate):
    forward + backward (3 products a layer) over the training steps, forward over validation."""
    bags, _ = dataset_bags(Path(f"data/{task}.npz"))
    train_idx, val_idx, _ = split_indices(len(bags), seed=0)
    train, val = bags.subset(train_idx), bags.subset(val_idx)
    config = _model_config("csc", get_task(task), train)
    steps = 3 * int(train.lengths.sum()) + int(val.lengths.sum())
    flops = 2.0 * _macs_per_step(config) * steps * k
    rows = recipe.batch_size * int(train.observations.shape[1])
    return flops / 1e9, flops / _gemm_flops_per_s(k, rows, config.encoder[0])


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


@contextlib.contextmanager
def _without_kernel() -> Iterator[None]:
    """Training with ``nn.LSTM``'s recurrence in place of the compiled loop."""
    applies = lstm_kernel.applies
    lstm_kernel.applies = lambda *tensors: False
    try:
        yield
    finally:
        lstm_kernel.applies = applies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="key")
    parser.add_argument("--members", type=int, nargs="+", default=[1, 5, 10])
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--floor-only", action="store_true", help="print the floor only")
    parser.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()
    recipe = replace(recipe_for(args.task, "csc"), max_epochs=args.epochs, patience=10**6)
    if args.floor_only:
        gflop, floor = _floor(args.task, recipe, 10)
        print(f"ten members: {gflop:.0f} GFLOP an epoch, {floor:.2f} s at the measured rate")
        return
    # One epoch first, not timed: a process's first training loads what it compiles and
    # imports once (the compiled recurrence, torch's optimiser machinery: a few seconds).
    _alone(args.task, replace(recipe, max_epochs=1), 1)
    first = _alone(args.task, recipe, args.epochs)
    together = {k: _together(args.task, recipe, args.epochs, k) for k in args.members}
    with _without_kernel():
        plain = _alone(args.task, recipe, args.epochs)
    last = _alone(args.task, recipe, args.epochs)
    alone = (first + last) / 2
    rows = [["1 alone (`train_model`)", f"{alone:.2f} ({first:.2f}, {last:.2f})", "1.00", "1.00"]]
    rows.append(["1 alone, the recurrence by `nn.LSTM` (as before the compiled loop)",
                 f"{plain:.2f}", f"{plain / alone:.2f}", f"{plain / alone:.2f}"])  # fmt: skip
    for k, seconds in together.items():
        rows.append([f"{k} together", f"{seconds:.2f}", f"{seconds / alone:.2f}",
                     f"{seconds / alone / k:.2f}"])  # fmt: skip
    verdict = ""
    if 10 in together:
        ratio = together[10] / alone
        gflop, floor = _floor(args.task, recipe, 10)
        verdict = (
            f"\nTen members together: {ratio:.2f}× one alone (target ≤ {TARGET}×: "
            f"{'met' if ratio <= TARGET else 'missed'}).\n\n"
            f"The arithmetic alone sets a floor: ten members' forward and backward products "
            f"are {gflop:.0f} GFLOP an epoch, {floor:.2f} s at this machine's measured "
            f"batched-product rate at their largest layer's shape (one thread, float32), "
            f"that is {floor / alone:.2f}× one member's whole epoch (whose own time is "
            "mostly per-step overhead, not arithmetic).\n"
        )
    body = (
        f"## Members trained together (`python -m benchmarks.member_training --task {args.task}`)"
        f"\n\n{machine_line(load)}\n\n"
        f"{args.task} CSC at its recipe (batch {recipe.batch_size}), {args.epochs} epochs each,"
        " early stopping off, repeat-0 split, one torch thread; seconds per epoch (validation"
        " included), after one untimed warm-up epoch. The alone baseline ran first and last;"
        " the figure is their mean. The"
        " `nn.LSTM` row is the same single member with torch's LSTM running the recurrence"
        " (what training ran before `models/lstm_kernel.py`), measured between them.\n\n"
        + markdown_table(["members", "s / epoch", "× one alone", "× one alone, per member"], rows)
        + verdict
    )
    print(body)
    write_section(f"member_training_{args.task}", body, args.out)


if __name__ == "__main__":
    main()
