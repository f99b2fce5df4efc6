"""``spectator models``: inspect checkpoints."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["app"]

app = typer.Typer(help="Inspect reward-model checkpoints.", no_args_is_help=True)


def _summary(meta: dict[str, Any], path: Path) -> list[tuple[str, str]]:
    model = meta.get("model", {})
    norm = model.get("normaliser", {})
    rows = [
        ("file", str(path)),
        ("name", f"{meta.get('task')}-{model.get('arch')}"),
        ("version", str(meta.get("version"))),
        ("architecture", str(model.get("arch"))),
        ("preset", str(model.get("preset"))),
        ("parameters", f"{meta.get('parameters', '?'):,}" if meta.get("parameters") else "?"),
        ("observation", f"{model.get('obs_dim')}: [{', '.join(model.get('obs_names', []))}]"),
        ("hidden size", str(0 if model.get("arch") == "isnn" else model.get("hidden_size"))),
        (
            "sizes",
            f"encoder {model.get('encoder')} head {model.get('head')} "
            f"dropout {model.get('dropout')} output {model.get('output_activation')}",
        ),
        ("normaliser", str(norm.get("kind"))),
        ("label scale", str(model.get("label_scale"))),
        ("seed", str(meta.get("seed"))),
        ("created", str(meta.get("created_at"))),
        ("content hash", f"{meta.get('content_hash')} (verified)"),
    ]
    for key, value in sorted(meta.get("metrics", {}).items()):
        rows.append((f"metric {key}", f"{value:.6g}" if isinstance(value, float) else str(value)))
    return rows


@app.command("show")
def show(
    path: Annotated[Path, typer.Argument(help="A .safetensors checkpoint.")],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the full metadata as JSON.")
    ] = False,
) -> None:
    """Print a checkpoint's metadata after verifying its content hash.

    Reads the file without unpickling anything; a pickle (.pt, .pkl) is refused.
    """
    from spectator.models.checkpoint_format import CheckpointError, read_checkpoint

    try:
        raw = read_checkpoint(path)
    except CheckpointError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    if as_json:
        typer.echo(json.dumps(raw.metadata, indent=2, sort_keys=True))
        return
    rows = _summary(raw.metadata, path)
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        typer.echo(f"{key:<{width}}  {value}")
