"""What ``spectator train`` runs: repeats with a progress bar and a summary.

Holds :func:`run_training`. Kept out of ``spectator/`` so the CLI module imports no torch.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import typer
from tqdm import tqdm

from spectator.models.config import ARCHITECTURES
from spectator.tasks.registry import get_task
from spectator.training.mil_training import EpochLog, TrainResult
from spectator.training.recipes import recipe_for
from spectator.training.runs import RunSpec, dataset_bags, run_dir, run_status, train_run

__all__ = ["pending_runs", "run_training"]


def _fail(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(2)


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
) -> list[dict[str, Any]]:
    try:
        get_task(task)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    if arch not in ARCHITECTURES:
        raise _fail(f"unknown model {arch!r}: choose one of {', '.join(ARCHITECTURES)}")
    data = data or Path("data") / f"{task}.npz"
    if not data.exists():
        raise _fail(f"no dataset at {data}: create it with `spectator data generate {task}`")
    config = recipe_for(task, arch, seed=seed, **overrides)
    bags, meta = None, None
    results = []
    for repeat in range(first_repeat, first_repeat + repeats):
        spec = RunSpec(task, arch, repeat, data, out, config, label_noise)
        folder = run_dir(out, task, arch, repeat, label_noise)
        status = run_status(spec)
        if status.finished:
            why = (
                f"; trained with another recipe: {status.other_recipe}"
                if status.other_recipe
                else ""
            )
            typer.echo(f"{task}-{arch} r{repeat:02d}: done already ({folder}{why}), skipped")
            results.append(train_run(spec))
            continue
        if status.starts_done:
            typer.echo(
                f"{task}-{arch} r{repeat:02d}: {status.starts_done} of {status.starts_wanted} "
                f"starts done ({folder}), training the rest"
            )
        if bags is None:
            bags, meta = dataset_bags(data)
        bar = tqdm(
            total=config.max_epochs
            * (status.starts_wanted - status.starts_done),  # early stopping may end a start sooner
            desc=f"{task}-{arch} r{repeat:02d}",
            disable=not progress,
            unit="epoch",
            dynamic_ncols=True,
        )

        def on_epoch(log: EpochLog, result: TrainResult, bar: tqdm = bar) -> None:
            bar.update(1)
            bar.set_postfix(
                train=f"{log.train_loss:.4g}",
                val=f"{log.val_return_mse:.4g}",
                best=f"{result.best_val_return_mse:.4g}@{result.best_epoch}",
            )

        metrics = train_run(spec, bags=bags, data_meta=meta, on_epoch=on_epoch)
        bar.close()
        typer.echo(
            f"{task}-{arch} r{repeat:02d}: best epoch {metrics['best_epoch']} of "
            f"{metrics['epochs_run']} in {metrics['train_seconds']:.0f} s; test return MSE "
            f"{metrics['test_return_mse']:.4g}, reward MSE {metrics['test_reward_mse']:.4g} "
            f"→ {folder}"
        )
        results.append(metrics)
    if len(results) > 1:
        for key in ("test_return_mse", "test_reward_mse"):
            values = [r[key] for r in results]
            sem = statistics.stdev(values) / len(values) ** 0.5
            typer.echo(
                f"{key}: mean {statistics.mean(values):.4g} ± {sem:.2g} (SEM, n={len(values)})"
            )
    return results


def pending_runs(lines: Iterable[str], out: Path) -> Iterator[str]:
    """The ``TASK ARCH REPEAT`` lines whose run under ``out`` is not finished, stripped.

    "Finished" is :func:`spectator.training.runs.run_status` under the task's default recipe, so a
    run with fewer starts than the recipe asks is pending. Blank lines are dropped; a line
    that is not ``TASK ARCH REPEAT`` with a known task and architecture ends with an error.
    """
    for line in lines:
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 3 or not fields[2].isdigit():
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
