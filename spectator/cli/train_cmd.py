"""``spectator train``: batched MIL training of one architecture on one task, N repeats."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["pending", "train"]

ARCH_HELP = "isnn (Instance Space NN), emb (Embedding Space LSTM), ins (Instance Space LSTM), csc"


def train(
    task: Annotated[str, typer.Option(help="Task name, e.g. key, timer, lunar_lander, dial.")],
    model: Annotated[str, typer.Option(help=ARCH_HELP)],
    repeats: Annotated[int, typer.Option(min=1, help="Repeats; repeat k uses split seed k.")] = 1,
    first_repeat: Annotated[int, typer.Option(min=0, help="Index of the first repeat.")] = 0,
    seed: Annotated[int, typer.Option(help="Base seed; repeat k trains with seed + k.")] = 0,
    data: Annotated[
        Path | None, typer.Option(help="Dataset .npz (default data/<task>.npz).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Where runs go: OUT/<task>/<arch>/rNN/.")] = Path(
        "runs"
    ),
    lr: Annotated[float | None, typer.Option(help="Override the task recipe's lr.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Override the batch size.")] = None,
    max_epochs: Annotated[int | None, typer.Option(help="Override the epoch limit.")] = None,
    patience: Annotated[int | None, typer.Option(help="Override early-stopping patience.")] = None,
    encoder_active: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Override the fraction of training steps each encoder ReLU unit starts "
            "active on (data-dependent initialisation; see training/relu_init.py).",
        ),
    ] = None,
    restarts: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Override how many independent starts a run trains; the one with the lowest "
            "validation return MSE is kept (metrics.json lists every start).",
        ),
    ] = None,
    label_noise: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Fraction of training/validation labels permuted among bags "
            "(Early et al. 2022, §4.4); runs go to OUT/<task>/<arch>/noise<F>/rNN.",
        ),
    ] = 0.0,
    threads: Annotated[int, typer.Option(min=1, help="torch threads (1 per job is best).")] = 1,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Train a MIL reward model on a task's return labels, with early stopping.

    Each repeat writes OUT/<task>/<arch>/rNN/{model.safetensors, metrics.json,
    history.json}. A repeat whose metrics.json records as many starts as the recipe asks is
    finished and skipped, so an interrupted sweep resumes where it stopped; one with fewer
    starts (interrupted between starts, or trained before the recipe asked for more) trains
    only the missing starts and keeps the best of all. A finished repeat trained with
    another recipe is kept as it is (the message says how it differs). Generate the dataset
    first with `spectator data generate`.
    """
    from spectator.cli.train_runner import run_training

    run_training(
        task=task,
        arch=model,
        repeats=repeats,
        first_repeat=first_repeat,
        seed=seed,
        data=data,
        out=out,
        overrides={
            "lr": lr,
            "batch_size": batch_size,
            "max_epochs": max_epochs,
            "patience": patience,
            "encoder_active": encoder_active,
            "restarts": restarts,
            "threads": threads,
        },
        label_noise=label_noise,
        progress=not quiet,
    )


def pending(
    out: Annotated[Path, typer.Option(help="Where runs go: OUT/<task>/<arch>/rNN/.")] = Path(
        "runs"
    ),
) -> None:
    """Filter a sweep's queue to the runs that still need training (for scripts).

    Reads lines `TASK ARCH REPEAT` on stdin and prints those whose run under OUT is not
    finished under the task's recipe (as `spectator train` would decide), in order.
    experiments/scripts/train_all.sh uses it to skip finished runs without starting one trainer
    each.
    """
    import sys

    from spectator.cli.train_runner import pending_runs

    for line in pending_runs(sys.stdin, out):
        typer.echo(line)
