"""``spectator models``: inspect checkpoints, and build ensembles from trained runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

__all__ = ["app"]

app = typer.Typer(
    help="Inspect reward-model checkpoints; build ensembles from trained runs.",
    no_args_is_help=True,
)


def _summary(meta: dict[str, Any], path: Path) -> list[tuple[str, str]]:
    from spectator.models.checkpoint_format import served_name

    model = meta.get("model", {})
    norm = model.get("normaliser", {})
    members = int(meta.get("members", 1))
    hidden = 0 if model.get("arch") == "isnn" else model.get("hidden_size")
    if members > 1 and isinstance(hidden, int):
        hidden_text = f"{members * hidden} ({members} members × {hidden})"
    else:
        hidden_text = str(hidden)
    rows = [
        ("file", str(path)),
        (
            "name",
            served_name({**meta, "task": meta.get("task"), "model": {"arch": model.get("arch")}}),
        ),
        ("version", str(meta.get("version"))),
        *([("members", f"{members} (ensemble: the mean reward)")] if "members" in meta else []),
        ("architecture", str(model.get("arch"))),
        ("preset", str(model.get("preset"))),
        ("parameters", f"{meta.get('parameters', '?'):,}" if meta.get("parameters") else "?"),
        ("observation", f"{model.get('obs_dim')}: [{', '.join(model.get('obs_names', []))}]"),
        ("hidden size", hidden_text),
        (
            "sizes",
            f"encoder {model.get('encoder')} head {model.get('head')} "
            f"dropout {model.get('dropout')} output {model.get('output_activation')}",
        ),
        ("normaliser", str(norm.get("kind")) + (" (each member its own)" if members > 1 else "")),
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


@app.command("ensemble")
def ensemble(
    runs: Annotated[
        Path,
        typer.Option(help="The runs of one task and architecture: RUNS/rNN/model.safetensors."),
    ],
    out: Annotated[
        Path,
        typer.Option(help="Models folder to write to: OUT/<task>-ens-<arch>/vN.safetensors."),
    ],
    repeats: Annotated[
        str | None,
        typer.Option(
            help="The repeats to take, comma-separated: --repeats 0,1,2,3,4 (default: every "
            "repeat with weights)."
        ),
    ] = None,
    variant: Annotated[str, typer.Option(help="Served as <task>-<variant>-<arch>.")] = "ens",
    best: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Take N of those runs, in repeat order: by default the N with the lowest "
            "validation return MSE (their metrics.json), so that a start that stalled on a "
            "plateau is left out, as a run's restarts are; with --by agreement, the N that "
            "agree most among themselves on --episodes.",
        ),
    ] = None,
    by: Annotated[
        str,
        typer.Option(
            help="How --best chooses: 'validation' (the runs' validation return MSE) or "
            "'agreement' (the linear correlation of the runs' per-step rewards on --episodes, "
            "no labels needed: for runs trained on preferences or ratings, which record no "
            "return MSE, or whose members train into basins the validation loss does not tell "
            "apart; docs/guide/label-efficiency.md).",
        ),
    ] = "validation",
    episodes: Annotated[
        str | None,
        typer.Option(
            help="With --by agreement: episodes of the runs' task to read the agreement on: a "
            "dataset file (spectator data generate's .npz) or a label store's URL (the "
            "episodes labelled there, of any kind: sqlite:///labels.db, postgresql://…); no "
            "label is read.",
        ),
    ] = None,
) -> None:
    """Write the runs as one ensemble checkpoint: the next version of <task>-ens-<arch>.

    The ensemble's reward is its members' mean; each member keeps its own normaliser (the
    repeats' splits differ). Each member's run, weights hash and metrics go into the
    metadata, and, for members trained on one split (spectator train --split-seed), the
    ensemble's own validation and test figures on it. The latest version holding the same
    members already is left as it is.
    """
    from spectator.models import CheckpointError, read_checkpoint
    from spectator.training.ensembles import (
        agreement_episodes,
        best_by_validation,
        most_agreeing_runs,
        repeat_folders,
        ship_ensemble,
    )
    from spectator.training.label_runs import LabelTrainingError

    def fail(message: str, code: int = 1) -> NoReturn:
        typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code)

    if by not in ("validation", "agreement"):
        fail(f"--by takes 'validation' or 'agreement', got {by!r}", 2)
    if by == "agreement" and (best is None or episodes is None):
        fail("--by agreement needs --best N and --episodes FILE.npz|URL", 2)
    if episodes is not None and by != "agreement":
        fail("--episodes is read by --by agreement only", 2)

    chosen = None
    if repeats is not None:
        items = [r.strip() for r in repeats.split(",")]
        if not all(r.isascii() and r.isdigit() for r in items):
            typer.secho(
                f"error: --repeats takes repeat numbers separated by commas, got {repeats!r}",
                fg=typer.colors.RED,
                err=True,
            )
            raise typer.Exit(2)
        chosen = [int(r) for r in items]
    folders = repeat_folders(runs, chosen)
    if not folders:
        typer.secho(f"error: no run with weights under {runs}/rNN/", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    if best is not None:
        try:
            if by == "agreement":
                assert episodes is not None
                # the episodes are read as the runs' task (agreement_episodes checks a file's)
                task = read_checkpoint(folders[0] / "model.safetensors").metadata["task"]
                folders = most_agreeing_runs(folders, agreement_episodes(episodes, task), best)
            else:
                folders = best_by_validation(folders, best)
        except (CheckpointError, FileNotFoundError, ValueError, LabelTrainingError) as exc:
            fail(str(exc))
    try:
        shipped = ship_ensemble(folders, out, variant=variant)
    except (CheckpointError, FileNotFoundError, ValueError) as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    members = ", ".join(Path(m["run"]).name for m in shipped.metadata["member_metrics"])
    if not shipped.written:
        typer.echo(
            f"nothing new: {shipped.name} v{shipped.version} ({shipped.path}) holds these "
            f"members already ({members})"
        )
        return
    metrics = shipped.metadata["metrics"]
    means = "; ".join(
        f"{k.removeprefix('members_mean_')} {v:.4g}"
        for k, v in metrics.items()
        if k.startswith("members_mean_")
    )
    own = "; ".join(f"{k} {v:.4g}" for k, v in metrics.items() if not k.startswith("members_"))
    typer.echo(
        f"wrote {shipped.name} v{shipped.version} → {shipped.path} "
        f"({len(folders)} members: {members}; members' mean {means or 'figures unknown'})"
        + (f"; the ensemble on their shared split: {own}" if own else "")
    )
