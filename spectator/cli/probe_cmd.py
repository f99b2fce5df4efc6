"""``spectator probe``: reward maps and hidden-state probes of a trained model, as PNGs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["probe"]


def probe(
    task: Annotated[str, typer.Option(help="timer, moving, key, charger or lunar_lander.")],
    checkpoint: Annotated[Path, typer.Option(help="A .safetensors checkpoint of that task.")],
    out: Annotated[
        Path,
        typer.Option(
            help="Folder for the PNGs (default data/probes, git-ignored; the pages' pictures "
            "of the shipped models are drawn with --out docs/paper/probes)."
        ),
    ] = Path("data/probes"),
) -> None:
    """Draw what a model learnt (Early et al. 2022, appendix G, figures A2–A5).

    Writes OUT/<task>-<arch>-rewards.png (predicted reward over the plane after scripted
    context prefixes: before/after the timer flips, with/without the key, charged or not)
    and OUT/<task>-<arch>-hidden.png (the 2-d hidden state along scripted probe
    trajectories, with the model's and the oracle's rewards).
    """
    from spectator.models import CheckpointError
    from spectator.tasks.probe_paths import PROBES
    from spectator.training.probing import write_probes

    if task not in PROBES:
        typer.secho(
            f"error: no probes for {task!r}: choose one of {', '.join(PROBES)}",
            fg=typer.colors.RED,
            err=True,
        )
        raise typer.Exit(2)
    try:
        paths = write_probes(task, checkpoint, out)
    except (CheckpointError, ValueError) as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    for path in paths:
        typer.echo(f"wrote {path}")
