"""``spectator train``: batched MIL training of one architecture on one task, N repeats, from a
dataset file or from the task's stored labels, and publishing the best repeat."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spectator.cli.values import positive

__all__ = ["pending", "train"]

ARCH_HELP = "isnn (Instance Space NN), emb (Embedding Space LSTM), ins (Instance Space LSTM), csc"
TRAIN_LABELS_HELP = (
    "Train from the task's labels in this label store (sqlite:///path.sqlite or "
    "postgresql://user@host/db) instead of a dataset file: every kind it holds, returns (POST "
    "/v1/labels for a model or a task, spectator labels import), pairwise preferences (POST "
    "/v1/preferences: Bradley-Terry loss) and ratings (POST /v1/ratings: ordinal loss). Split "
    "train/val/test 80/10/10 by sha256(episode_id), so an episode never changes split as "
    "labels grow; a preference trains only when both episodes are training ones, validates "
    "when both are train/val and one is val, else is a test pair; at least 10 labels of all "
    "kinds together."
)
WEIGHT_HELP = (
    "With --labels: the weight of the {kind} loss beside the return MSE (each the mean over "
    "its labels in a step). Default 1.0 (a toy measurement: benchmarks/label_form_weights.py)."
)
PRESET_HELP = (
    "With --labels: size the model as this preset (toy, nav2d, lunar) instead of the task's "
    "own (a built-in task's preset; a user task's rule from D: D<=16 encoder 64-32-32 head "
    "32-16, D<=64 128-64-64 / 64-32, larger 256-128-64 / 64-32)."
)


def train(
    task: Annotated[
        str,
        typer.Option(
            help="Task name: a built-in one (key, timer, lunar_lander, dial, ...) or, with "
            "--labels, a task of your own (POST /v1/tasks)."
        ),
    ],
    model: Annotated[str, typer.Option(help=ARCH_HELP)],
    repeats: Annotated[int, typer.Option(min=1, help="Repeats; repeat k uses split seed k.")] = 1,
    first_repeat: Annotated[int, typer.Option(min=0, help="Index of the first repeat.")] = 0,
    seed: Annotated[int, typer.Option(help="Base seed; repeat k trains with seed + k.")] = 0,
    data: Annotated[
        Path | None,
        typer.Option(
            help="Dataset .npz of this task (default data/<task>.npz); its task and feature "
            "count must be --task's."
        ),
    ] = None,
    labels: Annotated[str | None, typer.Option(help=TRAIN_LABELS_HELP)] = None,
    preset: Annotated[str | None, typer.Option(help=PRESET_HELP)] = None,
    publish: Annotated[
        Path | None,
        typer.Option(
            help="Then publish the best repeat (lowest validation figure) as the next "
            "<task>-<arch> version in this models folder (PUBLISH/<task>-<arch>/vN.safetensors)."
        ),
    ] = None,
    server: Annotated[
        str | None,
        typer.Option(
            help="After --publish, POST <URL>/v1/admin/reload so the running server serves "
            "the new version now."
        ),
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(envvar="SPECTATOR_TOKEN", help="Bearer token for --server's reload."),
    ] = None,
    out: Annotated[
        Path,
        typer.Option(
            help="Where runs go: OUT/<task>/<arch>/rNN/ (default data/runs, git-ignored; the "
            "paper sweep's committed runs are in runs/, --out runs)."
        ),
    ] = Path("data/runs"),
    lr: Annotated[float | None, typer.Option(help="Override the task recipe's lr.")] = None,
    batch_size: Annotated[
        int | None,
        typer.Option(
            help="Override the batch size (labels of each kind a step). A built-in task's is "
            "its recipe's; a user task's follows its training labels of the most numerous "
            "kind: the power of two nearest labels / 50, 8 to 128."
        ),
    ] = None,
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
    forget_bias: Annotated[
        float | None,
        typer.Option(
            help="Override the LSTM's forget-gate bias as training starts (the model's own: "
            "1.0; larger keeps the cell's memory longer at the start; docs/guide/retraining.md)."
        ),
    ] = None,
    return_huber: Annotated[
        float | None,
        typer.Option(
            callback=positive,
            help="Train on the Huber return loss instead of the squared error: quadratic "
            "within this many standard deviations of the training returns, linear beyond, so "
            "that a wrong return label pulls with a bounded force (0.5 was measured with noisy "
            "labels; docs/guide/retraining.md). Default: the squared error.",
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
    split_seed: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="Every repeat trains on this one split (seed S) instead of repeat k's own "
            "split k: the members of an ensemble (`spectator models ensemble`), whose test "
            "split none of them saw. Use its own --out. Not with --labels (their split is fixed "
            "by episode id).",
        ),
    ] = None,
    preference_weight: Annotated[
        float | None,
        typer.Option(min=0.0, help=WEIGHT_HELP.format(kind="preferences' Bradley-Terry")),
    ] = None,
    rating_weight: Annotated[
        float | None, typer.Option(min=0.0, help=WEIGHT_HELP.format(kind="ratings' ordinal"))
    ] = None,
    threads: Annotated[int, typer.Option(min=1, help="torch threads (1 per job is best).")] = 1,
    one_by_one: Annotated[
        bool,
        typer.Option(
            "--one-by-one",
            help="Train the repeats (and starts) one after another instead of together as one "
            "batched model (the default for more than one; the same records either way).",
        ),
    ] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Train a MIL reward model on a task's return labels, with early stopping.

    Each repeat writes OUT/<task>/<arch>/rNN/{model.safetensors, metrics.json,
    history.json}. A repeat whose metrics.json records as many starts as the recipe asks is
    finished and skipped, so an interrupted sweep resumes where it stopped; one with fewer
    starts (interrupted between starts, or trained before the recipe asked for more) trains
    only the missing starts and keeps the best of all. A finished repeat trained with
    another recipe is kept as it is (the message says how it differs).

    Data: a dataset file (--data, or data/<task>.npz from `spectator data generate`), or the
    task's stored labels (--labels URL): the task is a built-in one or a user task (its
    TASKS row; without one, the labels' D). A run from labels that were since added to is
    trained again. Preferences and ratings in the store train too (a store with only
    preferences trains: the model's return differences are then log-odds, and the
    checkpoint records their mean over the training bags; see training/label_forms.py);
    the first line counts the labels of each kind.
    A user task's model is sized from D (see --preset), z-scored on the
    training split, label scale 1; its recipe (training/recipes.py) takes 200 epochs at
    most, stops early after 30 without a better validation return MSE, with a batch size of
    the power of two nearest train bags / 50, within 8..128.
    """
    from spectator.cli.train_runner import Publish, run_training

    if server is not None and publish is None:
        typer.secho("error: --server reloads a server after --publish DIR", fg="red", err=True)
        raise typer.Exit(2)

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
            "forget_bias": forget_bias,
            "return_huber": return_huber,
            "restarts": restarts,
            "threads": threads,
            "preference_weight": preference_weight,
            "rating_weight": rating_weight,
        },
        label_noise=label_noise,
        progress=not quiet,
        labels=labels,
        preset=preset,
        publish=None if publish is None else Publish(publish, server, token),
        one_by_one=one_by_one,
        split_seed=split_seed,
    )


def pending(
    out: Annotated[
        Path,
        typer.Option(
            help="Where runs go: OUT/<task>/<arch>/rNN/ (default data/runs, git-ignored; the "
            "paper sweep's committed runs are in runs/, --out runs)."
        ),
    ] = Path("data/runs"),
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
