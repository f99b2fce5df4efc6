"""``spectator labels``: count the stored return labels, export them as a dataset, import
episodes and their labels from a file.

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
    help="Inspect, export and import return labels (POST /v1/labels; spectator labels import).",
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
    labelled and not, labels per source)."""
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


@app.command("export")
def export(
    model: Annotated[str, typer.Option(help="Model name <task>-<arch>, e.g. key-csc.")],
    out: Annotated[Path, typer.Option(help="Dataset file to write (.npz, plus a .json).")],
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    source: Annotated[
        list[str] | None, typer.Option(help="Only labels from this source (repeatable).")
    ] = None,
) -> None:
    """Write a model's labels in the dataset format of `spectator data`.

    Per-step rewards are unknown: each bag's return is credited to its last step, the
    metadata says "rewards_known": false, outcome classes are -1 (docs/guide/retraining.md).
    """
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


IMPORT_HELP = """Store a file's episodes and their return labels for a task, directly in the store.

Formats, by suffix: .npz, the project's dataset format (spectator data generate, spectator
labels export; its task must be --task), every bag an episode labelled with its return;
.jsonl (or .ndjson), one JSON object per line,
{"observations": [[...], ...], "return": 3.0, "episode_id": "run7-ep42"}, with "return"
optional (absent or null: stored unlabelled, to label later with POST /v1/labels) and
"episode_id" optional (1-128 characters; by default "import-" and 32 hex digits of the
episode's digest); .parquet (or .pq), the same fields as columns, which needs pyarrow.

The task must be built-in or defined in the store (POST /v1/tasks), and every observation
must have its D. Idempotent by episode_id: what is stored already is skipped; an episode_id
stored with another trajectory or return is an error. Everything is checked first and
written in one transaction: an error stores nothing (exit 2).
"""


@app.command("import", help=IMPORT_HELP)
def import_file(
    file: Annotated[Path, typer.Argument(help="Episodes: .npz, .jsonl or .parquet.")],
    task: Annotated[str, typer.Option(help="The task the episodes belong to.")],
    labels: Annotated[str | None, typer.Option(help=LABELS_HELP)] = None,
    source: Annotated[
        str, typer.Option(help="Source recorded for the episodes and labels (1-64 chars).")
    ] = "import",
) -> None:
    from spectator.labelstore import redact_url
    from spectator.training.label_export import label_store_url
    from spectator.training.label_import import (
        LabelImportError,
        import_episodes,
        read_episode_file,
    )

    url = label_store_url(labels)
    try:
        episodes = read_episode_file(file, task)
        result = import_episodes(url, task, episodes, source=source)
    except LabelImportError as exc:
        _fail(str(exc))
    typer.echo(f"imported {file} into {redact_url(url)}: {result.describe()}")
