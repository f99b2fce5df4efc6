"""``spectator labels``: count the stored labels of every kind (returns, preferences,
ratings), export them (a model's returns as a dataset, a task's labels of every kind as
JSONL), import episodes and their labels from a file.

Reads (and, for ``import``, writes) the label store directly by URL (``--labels``, else
``SPECTATOR_LABEL_STORE``, else the server's default ``sqlite:///data/labels.sqlite``), not
through the server.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, NoReturn

import typer

__all__ = ["app"]

app = typer.Typer(
    help="Inspect, export and import labels: returns, preferences and ratings (POST /v1/labels, "
    "/v1/preferences, /v1/ratings; spectator labels import).",
    no_args_is_help=True,
)

LABELS_HELP = (
    "Label store URL: sqlite:///path.sqlite or postgresql://user@host/db (default: "
    "$SPECTATOR_LABEL_STORE, else sqlite:///data/labels.sqlite)."
)


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


@app.command("stats")
def stats(
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Labels and steps per model and source (model form), and per task (task form: episodes,
    labelled with a return and not, return labels per source; preferences per source; ratings
    per level of the task's scale and per source)."""
    from spectator.labelstore import redact_url
    from spectator.training.label_export import (
        LabelReadError,
        label_stats,
        label_store_url,
        task_label_stats,
    )

    url = label_store_url(labels)
    try:
        rows, tasks = label_stats(url), task_label_stats(url)
    except LabelReadError as exc:
        _fail(str(exc))
    if as_json:
        typer.echo(json.dumps({"models": rows, "tasks": tasks}, indent=2))
        return
    typer.echo(f"labels in {redact_url(url)}")
    if not rows and not tasks:
        typer.echo("  none yet")
        return
    if rows:
        width = max(5, *(len(r["model"]) for r in rows))
        swidth = max(6, *(len(r["source"]) for r in rows))
        typer.echo(f"  {'model':<{width}}  {'source':<{swidth}}  {'labels':>7}  {'steps':>9}")
        for r in rows:
            typer.echo(
                f"  {r['model']:<{width}}  {r['source']:<{swidth}}  {r['labels']:>7}"
                f"  {r['steps']:>9}"
            )
        typer.echo(f"  total {sum(r['labels'] for r in rows)} labels")
    for t in tasks:
        by_source = ", ".join(f"{s} {n}" for s, n in t["sources"].items()) or "none"
        typer.echo(
            f"  task {t['task']}: {t['episodes']} episodes ({t['steps']} steps), {t['labelled']}"
            f" labelled, {t['unlabelled']} unlabelled; labels by source: {by_source}"
        )
        if t["preferences"]:
            judges = ", ".join(f"{s} {n}" for s, n in t["preference_sources"].items())
            typer.echo(f"    preferences: {t['preferences']}; by source: {judges}")
        if t["ratings"]:
            levels = ", ".join(f"{v} {n}" for v, n in t["rating_levels"].items())
            raters = ", ".join(f"{s} {n}" for s, n in t["rating_sources"].items())
            typer.echo(f"    ratings: {t['ratings']} ({levels}); by source: {raters}")


@app.command("export")
def export(
    out: Annotated[
        Path,
        typer.Option(help="File to write: .npz (plus a .json) for --model, .jsonl for --task."),
    ],
    model: Annotated[
        str | None, typer.Option(help="A model's return labels <task>-<arch>, e.g. key-csc.")
    ] = None,
    task: Annotated[
        str | None,
        typer.Option(
            help="A task's episodes and labels of every kind (returns, ratings, "
            "preferences, its scale), as JSONL for spectator labels import."
        ),
    ] = None,
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    source: Annotated[
        list[str] | None, typer.Option(help="Only labels from this source (repeatable).")
    ] = None,
) -> None:
    """Write a model's labels in the dataset format of `spectator data` (--model), or a task's
    labels of every kind as JSONL (--task).

    --model: per-step rewards are unknown: each bag's return is credited to its last step, the
    metadata says "rewards_known": false, outcome classes are -1 (docs/guide/retraining.md).
    --task: the task's stored scale, its stored episodes (each with its return and rating),
    its models' model-form labels (as episodes with their return) and its preferences, one
    JSON object a line, as `spectator labels import FILE --task NAME` reads them.
    """
    if (model is None) == (task is None):
        _fail("give one of --model (a dataset of return labels) and --task (every kind, JSONL)")
    if task is not None:
        _export_task(task, out, labels, source or ())
        return
    assert model is not None
    if out.suffix != ".npz":
        _fail(f"--out must name a .npz file, got {out}")
    from spectator.tasks.registry import UnknownTaskError, get_task
    from spectator.training.label_export import (
        LabelReadError,
        export_labels,
        label_store_url,
        task_of,
    )

    try:
        obs_names = get_task(task_of(model)).obs_names
    except (UnknownTaskError, ValueError) as exc:
        _fail(str(exc))
    try:
        path, found = export_labels(
            label_store_url(labels), model, out, sources=source or (), obs_names=obs_names
        )
    except LabelReadError as exc:
        _fail(str(exc))
    except ValueError as exc:
        _fail(str(exc), 1)
    sources = ", ".join(f"{k} {v}" for k, v in found.source_counts().items())
    typer.echo(f"exported {len(found)} labels of {model} ({sources}) to {path}")


def _export_task(task: str, out: Path, labels: str | None, sources: list[str] | tuple[()]) -> None:
    if out.suffix.lower() not in (".jsonl", ".ndjson"):
        _fail(f"--out must name a .jsonl file with --task, got {out}")
    from spectator.training.label_export import (
        LabelReadError,
        export_task_labels,
        label_store_url,
    )

    try:
        path, summary = export_task_labels(label_store_url(labels), task, out, sources=sources)
    except LabelReadError as exc:
        _fail(str(exc))
    typer.echo(f"exported {summary.describe()} to {path}")


IMPORT_HELP = """Store a file's episodes and their labels for a task, directly in the store.

Formats, by suffix: .npz, the project's dataset format (spectator data generate, spectator
labels export --model; its task must be --task), every bag an episode labelled with its return;
.jsonl (or .ndjson), one JSON object per line,
{"observations": [[...], ...], "return": 3.0, "episode_id": "run7-ep42"}, with "return"
optional (absent or null: stored unlabelled, to label later with POST /v1/labels) and
"episode_id" optional (1-128 characters; by default "import-" and 32 hex digits of the
episode's digest), and optional "rating" (a level of the task's scale, name or index),
"source", "return_source", "rating_source"; lines {"kind": "preference", "a": ID, "b": ID,
"preferred": "a"|"b"|"tie", "preference_id"?, "source"?} between episodes of the file or
of the store, and one {"kind": "scale", "scale": [worst, ..., best]} (spectator labels export
--task writes this format); .parquet (or .pq), the episode fields as columns, which needs
pyarrow.

The task must be built-in or defined in the store (POST /v1/tasks), and every observation
must have its D, every rating be on the task's scale. Idempotent by episode_id and
preference_id: what is stored already is skipped; an episode_id stored with another
trajectory, return or rating, or a preference_id with another preference, is an error.
Everything is checked first and written in one transaction: an error stores nothing (exit 2).
"""


@app.command("import", help=IMPORT_HELP)
def import_file(
    file: Annotated[Path, typer.Argument(help="Episodes and labels: .npz, .jsonl or .parquet.")],
    task: Annotated[str, typer.Option(help="The task the episodes belong to.")],
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    source: Annotated[
        str,
        typer.Option(
            help="Source recorded for the episodes and labels that name none (1-64 chars)."
        ),
    ] = "import",
) -> None:
    from spectator.labelstore import redact_url
    from spectator.training.label_export import label_store_url
    from spectator.training.label_import import (
        LabelImportError,
        import_episodes,
        read_label_file,
    )

    url = label_store_url(labels)
    try:
        found = read_label_file(file, task)
        result = import_episodes(
            url,
            task,
            found.episodes,
            source=source,
            preferences=found.preferences,
            scale=found.scale,
        )
    except LabelImportError as exc:
        _fail(str(exc))
    typer.echo(f"imported {file} into {redact_url(url)}: {result.describe()}")
