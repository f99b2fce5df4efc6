"""``spectator evaluate``: the figures of finished training runs, and shipping the best ones."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["evaluate"]


def _mean_sem(runs: list[dict[str, Any]], key: str) -> str:
    values = [float(r[key]) for r in runs if r.get(key) is not None]
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.4g}"
    sem = statistics.stdev(values) / len(values) ** 0.5
    return f"{statistics.fmean(values):.4g} ± {sem:.2g}"


def evaluate(
    runs: Annotated[
        Path,
        typer.Option(
            help="Folder of runs written by `spectator train` (its default, data/runs; the "
            "paper sweep's committed runs: --runs runs)."
        ),
    ] = Path("data/runs"),
    ship: Annotated[
        Path | None,
        typer.Option(
            help="Also publish each task/architecture's best repeat (by validation reward "
            "MSE, or return MSE where runs have no per-step figure) as "
            "SHIP/<task>-<arch>/vN.safetensors with its metrics beside it (e.g. "
            "models/checkpoints); N goes up when the best run changes."
        ),
    ] = None,
) -> None:
    """Print each task and architecture's test-split figures (mean ± SEM over repeats).

    Reads RUNS/<task>/<arch>/rNN/metrics.json: return MSE is the mean over test bags,
    reward MSE is pooled over steps (only where the data has per-step rewards). The paper
    comparison pages are written by `python -m experiments.results_table`.
    """
    from spectator.training.shipping import (
        MissingRunWeightsError,
        collect_runs,
        selection,
        ship_best,
    )

    found = collect_runs(runs)
    if not found:
        typer.secho(f"error: no finished runs under {runs}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2)
    rows = [("model", "repeats", "test return MSE", "test reward MSE", "best repeat")]
    for (task, arch), group in sorted(found.items()):
        metric, _ = selection(group)
        best = min(group, key=lambda r: r[metric])
        rows.append(
            (
                f"{task}-{arch}",
                str(len(group)),
                _mean_sem(group, "test_return_mse"),
                _mean_sem(group, "test_reward_mse"),
                f"r{int(best['repeat']):02d} ({metric} {best[metric]:.4g})",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        typer.echo("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)))
    if ship is not None:
        try:
            shipped = ship_best(found, ship)
        except MissingRunWeightsError as exc:
            typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
            raise typer.Exit(2) from None
        for name, path, record in shipped:
            figures = f"val return MSE {record['val_return_mse']:.4g}"
            if record.get("val_reward_mse") is not None:
                figures += f", reward MSE {record['val_reward_mse']:.4g}"
            typer.echo(
                f"shipped {name} v{record['version']} (repeat {record['repeat']}, {figures}; "
                f"{record['selected_by']}) → {path}"
            )
