"""``spectator retrain``: fine-tune a served model on its base data plus the stored labels,
and publish the result as a new version only if it is not worse on the base test split (a
built-in task), or on the test split of its own labels (a user task, which has no base data).

Exit status: 0 when a version was published (or a dry run passed), 3 when the gate refused
the candidate, 2 when retraining could not start (or publish): the library raises, this prints.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from spectator.cli.labels_cmd import LABELS_HELP
from spectator.cli.values import positive

if TYPE_CHECKING:
    from spectator.training.retrain import RetrainReport, RetrainSpec

__all__ = ["reload_server", "retrain"]

REFUSED = 3


def _default_models_dir() -> Path:
    env = os.environ.get("SPECTATOR_MODELS_DIR")
    if env:
        return Path(env)
    # The shipped checkpoints, found without importing spectator.models (and torch).
    spec = importlib.util.find_spec("spectator.models")
    if spec is None or spec.origin is None:
        return Path("models/checkpoints")
    return Path(spec.origin).resolve().parent / "checkpoints"


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(code)


def reload_server(url: str, token: str | None) -> bool:
    """``POST <url>/v1/admin/reload`` so a running server serves what was just published;
    a failure is a warning (the server also finds new versions at its next poll)."""
    import httpx

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        answer = httpx.post(f"{url.rstrip('/')}/v1/admin/reload", headers=headers, timeout=30)
    except httpx.HTTPError as exc:
        typer.secho(f"warning: reload of {url} failed: {exc}", fg="yellow", err=True)
        return False
    if answer.status_code != 200:
        typer.secho(
            f"warning: {url} answered {answer.status_code} to the reload: {answer.text[:300]}",
            fg="yellow",
            err=True,
        )
        return False
    typer.echo(f"{url} reloaded: added {', '.join(answer.json().get('added', [])) or 'nothing'}")
    return True


def _run_with_progress(spec: RetrainSpec, epochs: int, quiet: bool) -> RetrainReport:
    """Runs the retrain with a progress bar of its ``epochs`` (none when ``quiet``); a retrain
    that cannot start or publish exits with status 2 and its message."""
    from tqdm import tqdm

    from spectator.training.mil_training import EpochLog, TrainResult
    from spectator.training.retrain import RetrainError
    from spectator.training.retrain import retrain as run_retrain

    desc = f"retrain {spec.model}"
    bar = None if quiet else tqdm(total=epochs, desc=desc, unit="epoch")

    def on_epoch(log: EpochLog, result: TrainResult) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(val_return_mse=f"{log.val_return_mse:.4g}", best=result.best_epoch)

    try:
        return run_retrain(spec, on_epoch=on_epoch, echo=typer.echo if bar is None else tqdm.write)
    except (RetrainError, ValueError) as exc:
        raise _fail(str(exc)) from None
    finally:
        if bar is not None:
            bar.close()


def retrain(
    model: Annotated[str, typer.Option(help="Model name <task>-<arch>, e.g. key-csc.")],
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    base_dataset: Annotated[
        Path | None,
        typer.Option(help="Base dataset .npz (default data/<task>.npz; built-in tasks only)."),
    ] = None,
    models: Annotated[
        Path | None,
        typer.Option(
            help="Served checkpoints: the current version is read and the new one written "
            "here (default $SPECTATOR_MODELS_DIR, else the shipped models/checkpoints)."
        ),
    ] = None,
    from_scratch: Annotated[
        bool, typer.Option(help="Train a fresh model instead of fine-tuning the current one.")
    ] = False,
    source: Annotated[
        list[str] | None, typer.Option(help="Only labels from this source (repeatable).")
    ] = None,
    tolerance: Annotated[
        float,
        typer.Option(
            min=0.0, help="Relative slack of the gate: publish if base test MSE ≤ current × (1+T)."
        ),
    ] = 0.0,
    lr: Annotated[float | None, typer.Option(help="Learning rate.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Batch size.")] = None,
    max_epochs: Annotated[int | None, typer.Option(help="Epoch limit.")] = None,
    patience: Annotated[int | None, typer.Option(help="Early-stopping patience.")] = None,
    seed: Annotated[int | None, typer.Option(help="Training seed.")] = None,
    return_huber: Annotated[
        float | None,
        typer.Option(
            callback=positive,
            help="Train on the Huber return loss at this many training-return standard "
            "deviations, as `spectator train --return-huber` (default: the squared error).",
        ),
    ] = None,
    split_seed: Annotated[
        int | None, typer.Option(help="Base split seed (default: the current checkpoint's).")
    ] = None,
    label_split_seed: Annotated[
        int,
        typer.Option(
            help="Seed of a built-in task's labels' split (a user task's labels split by "
            "sha256(episode_id))."
        ),
    ] = 0,
    label_repeat: Annotated[
        int, typer.Option(min=1, help="Times each training label is seen per epoch.")
    ] = 1,
    max_base_bags: Annotated[
        int | None, typer.Option(min=1, help="Use at most this many base training bags.")
    ] = None,
    threads: Annotated[int, typer.Option(min=1, help="torch threads.")] = 1,
    dry_run: Annotated[bool, typer.Option(help="Evaluate and report; never publish.")] = False,
    report: Annotated[
        Path | None, typer.Option(help="Write the report (gate, metrics, data) as JSON here.")
    ] = None,
    reload: Annotated[
        str | None,
        typer.Option(
            help="After publishing, POST <URL>/v1/admin/reload so a running server serves the "
            "new version now (it also finds it at its next poll)."
        ),
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(envvar="SPECTATOR_TOKEN", help="Bearer token for --reload."),
    ] = None,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Retrain a model on its base data plus the stored labels; publish only if not worse.

    Built-in task: fine-tunes the highest version of MODEL under --models (or trains afresh)
    on the base dataset's training split plus 80% of the task's labels (either form),
    early-stops on both validation splits, and scores current and candidate on the base
    test split (the gate) and on the held-out labels.

    User task (no base data; the base options are refused): trains on the task's labels
    split 80/10/10 by sha256(episode_id), the split of `spectator train --labels`, early-stops
    on its validation part and gates on its test part, which stays put as labels grow.

    A candidate that passes is written as the next version; the gate, the split it was
    computed on and its numbers are printed and stored in the checkpoint's metadata.
    """
    from spectator.training.label_export import label_store_url
    from spectator.training.retrain import RetrainError, RetrainSpec, retrain_config

    overrides: dict[str, Any] = {
        "lr": lr,
        "batch_size": batch_size,
        "max_epochs": max_epochs,
        "patience": patience,
        "seed": seed,
        "return_huber": return_huber,
        "threads": threads,
    }
    try:
        # The batch size of a user task's recipe follows its labels: decided by the retrain.
        epochs = retrain_config(model, from_scratch=from_scratch, **overrides).max_epochs
    except RetrainError as exc:
        raise _fail(str(exc)) from None
    spec = RetrainSpec(
        model=model,
        labels=label_store_url(labels),
        models_dir=models or _default_models_dir(),
        base_dataset=base_dataset,
        from_scratch=from_scratch,
        train_overrides=overrides,
        sources=tuple(source or ()),
        split_seed=split_seed,
        label_split_seed=label_split_seed,
        label_repeat=label_repeat,
        max_base_bags=max_base_bags,
        tolerance=tolerance,
        dry_run=dry_run,
    )
    done = _run_with_progress(spec, epochs, quiet)
    if report is not None:
        done.write(report)
    if done.published and reload:
        reload_server(reload, token)
    if not done.gate.passed:
        raise typer.Exit(REFUSED)
