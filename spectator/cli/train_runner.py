"""What ``spectator train`` runs: repeats with a progress bar and a summary, from a dataset file
or from a task's stored labels, and publishing the best repeat.

Holds :func:`run_training`, :func:`pending_runs` and :class:`Publish`. Kept out of
``train_cmd`` so the CLI module imports no torch.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer
from tqdm import tqdm

from spectator.models.config import ARCHITECTURES, Architecture
from spectator.models.presets import PRESETS
from spectator.tasks.registry import UnknownTaskError, get_task
from spectator.training.member_training import MemberEpoch
from spectator.training.mil_training import EpochLog, TrainConfig, TrainResult
from spectator.training.recipes import recipe_for
from spectator.training.runs import (
    RunData,
    RunSpec,
    dataset_bags,
    run_dir,
    run_status,
    train_run,
    train_runs,
)

__all__ = ["Publish", "pending_runs", "run_training"]

TASK_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")


def _fail(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(2)


@dataclass(frozen=True)
class Publish:
    """Where to publish the best repeat, and the server to reload afterwards."""

    dest: Path
    server: str | None = None
    token: str | None = None


def _dataset_source(task: str, data: Path | None) -> tuple[Path, Any, dict[str, Any]]:
    """The dataset's path, bags and metadata, checked against the built-in task ``task``."""
    try:
        spec = get_task(task)
    except UnknownTaskError as exc:
        raise _fail(
            f"{exc}; a task of your own trains from its stored labels: pass --labels URL"
        ) from None
    from spectator.training.datasets import DatasetError

    path = data or Path("data") / f"{task}.npz"
    if not path.exists():
        raise _fail(f"no dataset at {path}: create it with `spectator data generate {task}`")
    try:
        bags, meta = dataset_bags(path)
    except DatasetError as exc:
        raise _fail(str(exc)) from None
    holds = meta.get("task")
    if holds != task:
        raise _fail(f"{path} holds task {holds!r}, not {task!r}: pass --task {holds} or its data")
    obs_dim = bags.observations.shape[2]
    if obs_dim != spec.obs_dim:
        raise _fail(
            f"{path} observes {obs_dim} features; task {task!r} observes {spec.obs_dim} "
            f"({', '.join(spec.obs_names)})"
        )
    return path, bags, meta


def _label_source(
    task: str, arch: Architecture, labels: str, preset: str | None
) -> tuple[RunData, str]:
    """The task's stored labels as a run's data, and a line that says what they are."""
    from spectator.training.label_runs import (
        LabelTrainingError,
        label_model_config,
        load_label_data,
    )

    try:
        found = load_label_data(labels, task)
    except LabelTrainingError as exc:
        raise _fail(str(exc)) from None
    config = label_model_config(found.task, arch, found.train, preset)
    shape = "-".join(map(str, config.encoder)) + " → " + "-".join(map(str, config.head))
    line = (
        f"{task} ({found.task.describe()}): {found.describe()}; model {arch} {shape} "
        f"({config.preset})"
    )
    data = RunData(
        found.train,
        found.val,
        found.test,
        config,
        found.store,
        found.record(),
        found.forms,
        found.training_labels(),
    )
    return data, line


def _figure(value: float | None) -> str:
    return "–" if value is None else f"{value:.4g}"


def _form_figures(metrics: dict[str, Any]) -> str:
    """The held-out figures of a run trained with preferences or ratings ('' without)."""
    if "label_forms" not in metrics:
        return ""
    return (
        f", pair accuracy {_figure(metrics.get('test_pair_accuracy'))}, rating accuracy "
        f"{_figure(metrics.get('test_rating_accuracy'))}"
    )


def run_training(
    *,
    task: str,
    arch: str,
    repeats: int,
    first_repeat: int,
    seed: int,
    data: Path | None,
    out: Path,
    overrides: dict[str, Any],
    progress: bool,
    label_noise: float = 0.0,
    labels: str | None = None,
    preset: str | None = None,
    publish: Publish | None = None,
    one_by_one: bool = False,
    split_seed: int | None = None,
) -> list[dict[str, Any]]:
    """Trains the repeats (from ``data``, or from the task's labels in the store ``labels``),
    prints each and a summary, and publishes the best when ``publish`` says where."""
    if arch not in ARCHITECTURES:
        raise _fail(f"unknown model {arch!r}: choose one of {', '.join(ARCHITECTURES)}")
    model: Architecture = arch
    if labels is not None and data is not None:
        raise _fail("pass --data FILE or --labels URL, not both")
    if preset is not None and labels is None:
        raise _fail("--preset sizes a model trained from labels: pass --labels URL")
    weights = [k for k in ("preference_weight", "rating_weight") if overrides.get(k) is not None]
    if weights and labels is None:
        flags = ", ".join("--" + k.replace("_", "-") for k in weights)
        raise _fail(f"{flags} weigh preferences and ratings from a label store: pass --labels URL")
    if split_seed is not None and labels is not None:
        raise _fail("--split-seed chooses a dataset's split; stored labels split by episode id")
    if preset is not None and preset not in PRESETS:
        raise _fail(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    # A run from labels has them in run_data (its checkpoint records their store), not a path.
    run_data, bags, meta, path = None, None, None, Path()
    if labels is not None:
        if not TASK_NAME.fullmatch(task):
            raise _fail(f"task names match ^[a-z][a-z0-9_]{{0,63}}$, got {task!r}")
        run_data, line = _label_source(task, model, labels, preset)
        typer.echo(line)
        labels_n = len(run_data.train) if run_data.train_labels is None else run_data.train_labels
        config = recipe_for(task, arch, labels=labels_n, seed=seed, **overrides)
    else:
        path, bags, meta = _dataset_source(task, data)
        config = recipe_for(task, arch, seed=seed, **overrides)
    results: list[dict[str, Any]] = []
    specs = []
    for repeat in range(first_repeat, first_repeat + repeats):
        spec = RunSpec(task, model, repeat, path, out, config, label_noise, split_seed)
        try:
            run_status(spec)
        except ValueError as e:  # a finished run on another split
            raise _fail(str(e)) from None
        if run_data is not None:
            folder = run_dir(out, task, arch, repeat, label_noise)
            _discard_if_stale(folder, run_data, task, arch, repeat)
        specs.append(spec)
    if not one_by_one and repeats * max(config.restarts, 1) > 1:
        results = _train_together(specs, config, bags, meta, run_data, progress)
    else:
        for spec in specs:
            folder = run_dir(out, task, arch, spec.repeat, label_noise)
            metrics = _train_one(spec, folder, config, bags, meta, run_data, progress)
            metrics["_dir"] = str(folder)
            results.append(metrics)
    _summarise(results)
    if publish is not None:
        _publish(task, arch, results, publish)
    return results


def _train_together(
    specs: list[RunSpec],
    config: TrainConfig,
    bags: Any,
    meta: dict[str, Any] | None,
    data: RunData | None,
    progress: bool,
) -> list[dict[str, Any]]:
    """Every start of every unfinished repeat trained as one batched model (train_runs)."""
    fresh = []
    for spec in specs:
        status = run_status(spec)
        name = f"{spec.task}-{spec.arch} r{spec.repeat:02d}"
        folder = run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise)
        if status.finished:
            why = (
                f"; trained with another recipe: {status.other_recipe}"
                if status.other_recipe
                else ""
            )
            typer.echo(f"{name}: done already ({folder}{why}), skipped")
        elif status.starts_done:
            typer.echo(
                f"{name}: {status.starts_done} of {status.starts_wanted} starts done "
                f"({folder}), training the rest alone"
            )
        else:
            fresh.append(spec)
    members = len(fresh) * max(config.restarts, 1)
    if members:
        starts = max(config.restarts, 1)
        typer.echo(
            f"training {members} members together ({len(fresh)} repeats × {starts} starts;"
            " --one-by-one trains them in turn)"
        )
    bar = tqdm(
        total=config.max_epochs * members,  # early stopping may end a member sooner
        desc=f"{specs[0].task}-{specs[0].arch} ×{members}",
        disable=not progress or not members,
        unit="epoch",
        dynamic_ncols=True,
    )

    def on_epoch(event: MemberEpoch) -> None:
        bar.update(1)
        bar.set_postfix(best=f"{event.result.criterion:.4g}@{event.result.best_epoch}")

    metrics_list = train_runs(specs, bags=bags, data_meta=meta, data=data, on_epoch=on_epoch)
    bar.close()
    for spec, metrics in zip(specs, metrics_list, strict=True):
        folder = run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise)
        if spec in fresh:
            typer.echo(
                f"{spec.task}-{spec.arch} r{spec.repeat:02d}: best epoch {metrics['best_epoch']} "
                f"of {metrics['epochs_run']} (batch {config.batch_size}); test return MSE "
                f"{_figure(metrics['test_return_mse'])}, reward MSE "
                f"{_figure(metrics['test_reward_mse'])}{_form_figures(metrics)} → {folder}"
            )
        metrics["_dir"] = str(folder)
    return metrics_list


def _discard_if_stale(folder: Path, data: RunData, task: str, arch: str, repeat: int) -> None:
    from spectator.training.label_runs import LabelTrainingError, discard_stale_run

    try:
        before = discard_stale_run(folder, data.record["labels_fingerprint"])
    except LabelTrainingError as exc:
        raise _fail(str(exc)) from None
    if before is not None:
        typer.echo(
            f"{task}-{arch} r{repeat:02d}: trained on {before} labels before, "
            f"{data.record['labels']} now: training again"
        )


def _train_one(
    spec: RunSpec,
    folder: Path,
    config: TrainConfig,
    bags: Any,
    meta: dict[str, Any] | None,
    data: RunData | None,
    progress: bool,
) -> dict[str, Any]:
    """One repeat: read back when finished, else trained (or extended) with a progress bar."""
    name = f"{spec.task}-{spec.arch} r{spec.repeat:02d}"
    status = run_status(spec)
    if status.finished:
        why = f"; trained with another recipe: {status.other_recipe}" if status.other_recipe else ""
        typer.echo(f"{name}: done already ({folder}{why}), skipped")
        return train_run(spec)
    if status.starts_done:
        typer.echo(
            f"{name}: {status.starts_done} of {status.starts_wanted} starts done ({folder}), "
            "training the rest"
        )
    bar = tqdm(
        total=config.max_epochs
        * (status.starts_wanted - status.starts_done),  # early stopping may end a start sooner
        desc=name,
        disable=not progress,
        unit="epoch",
        dynamic_ncols=True,
    )

    def on_epoch(log: EpochLog, result: TrainResult) -> None:
        bar.update(1)
        bar.set_postfix(
            train=f"{log.train_loss:.4g}",
            val=f"{log.criterion:.4g}",
            best=f"{result.criterion:.4g}@{result.best_epoch}",
        )

    metrics = train_run(spec, bags=bags, data_meta=meta, data=data, on_epoch=on_epoch)
    bar.close()
    typer.echo(
        f"{name}: best epoch {metrics['best_epoch']} of {metrics['epochs_run']} in "
        f"{metrics['train_seconds']:.0f} s (batch {config.batch_size}); test return MSE "
        f"{_figure(metrics['test_return_mse'])}, reward MSE "
        f"{_figure(metrics['test_reward_mse'])}{_form_figures(metrics)} → {folder}"
    )
    return metrics


def _summarise(results: list[dict[str, Any]]) -> None:
    if len(results) < 2:
        return
    for key in ("test_return_mse", "test_reward_mse"):
        values = [r[key] for r in results if r.get(key) is not None]
        if len(values) < 2:
            continue
        sem = statistics.stdev(values) / len(values) ** 0.5
        typer.echo(f"{key}: mean {statistics.mean(values):.4g} ± {sem:.2g} (SEM, n={len(values)})")


def _publish(task: str, arch: str, results: list[dict[str, Any]], publish: Publish) -> None:
    """Ships the best of the runs just trained as the next ``<task>-<arch>`` version."""
    from spectator.cli.retrain_cmd import reload_server
    from spectator.training.shipping import MissingRunWeightsError, selection, ship_best

    name = f"{task}-{arch}"
    try:
        shipped = ship_best({(task, arch): results}, publish.dest)
    except MissingRunWeightsError as exc:
        raise _fail(str(exc)) from None
    metric, selected_by = selection(results)
    if shipped:
        [(_, target, record)] = shipped
        typer.echo(
            f"published {name} v{record['version']} → {target} (repeat "
            f"r{int(record['repeat']):02d} of {len(results)}, {selected_by}: "
            f"{record[metric]:.4g}; test return MSE {_figure(record.get('test_return_mse'))})"
        )
    else:
        typer.echo(
            f"nothing new to publish: the best repeat is {name}'s current version in "
            f"{publish.dest / name} already"
        )
    if publish.server:
        reload_server(publish.server, publish.token)


def pending_runs(lines: Iterable[str], out: Path) -> Iterator[str]:
    """The ``TASK ARCH REPEAT`` lines whose run under ``out`` is not finished, stripped.

    "Finished" is :func:`spectator.training.runs.run_status` under the task's default recipe, so a
    run with fewer starts than the recipe asks is pending. Blank lines are dropped; a line
    that is not ``TASK ARCH REPEAT`` with a known architecture ends with an error.
    """
    for line in lines:
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 3 or not (fields[2].isascii() and fields[2].isdigit()):
            raise _fail(f"expected lines `TASK ARCH REPEAT`, got {line.strip()!r}")
        task, arch, repeat = fields[0], fields[1], int(fields[2])
        if arch not in ARCHITECTURES:
            raise _fail(f"unknown model {arch!r}: choose one of {', '.join(ARCHITECTURES)}")
        try:
            recipe = recipe_for(task, arch)
        except KeyError as exc:
            raise _fail(str(exc.args[0])) from None
        spec = RunSpec(task, arch, repeat, Path(), out, recipe)
        if not run_status(spec).finished:
            yield f"{task} {arch} {repeat}"
