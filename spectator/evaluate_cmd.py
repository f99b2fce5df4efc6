"""``spectator evaluate``: results tables from finished runs, and shipping the best models."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["evaluate"]


def evaluate(
    runs: Annotated[Path, typer.Option(help="Folder of runs written by `spectator train`.")] = Path(
        "runs"
    ),
    out: Annotated[Path, typer.Option(help="Markdown file to write.")] = Path("docs/results.md"),
    ship: Annotated[
        Path | None,
        typer.Option(
            help="Also publish each task/architecture's best repeat (by validation return "
            "MSE) as SHIP/<task>-<arch>/vN.safetensors with its metrics beside it (e.g. "
            "models/checkpoints); N goes up when the best run changes."
        ),
    ] = None,
    readme: Annotated[
        Path | None,
        typer.Option(
            help="Also rewrite the `results` section (between its BEGIN/END markers) of this "
            "markdown file, e.g. README.md, with the reward-MSE tables."
        ),
    ] = None,
) -> None:
    """Write the paper-style results tables (mean ± SEM over repeats, paper beside ours).

    Reads RUNS/<task>/<arch>/rNN/metrics.json; the test split of each repeat gives its
    return MSE (mean over bags) and reward MSE (pooled over steps).
    """
    from training.doc_sections import write_section
    from training.results_table import collect_runs, readme_summary, results_markdown, ship_best

    found = collect_runs(runs)
    if not found:
        typer.secho(f"error: no finished runs under {runs}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2)
    command = f"spectator evaluate --runs {runs} --out {out}"
    command += (f" --ship {ship}" if ship else "") + (f" --readme {readme}" if readme else "")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(results_markdown(found, command))
    typer.echo(f"wrote {out} from {sum(len(v) for v in found.values())} runs")
    if readme is not None:
        try:
            write_section(readme, "results", readme_summary(found, command))
        except (OSError, ValueError) as exc:
            typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
            raise typer.Exit(2) from None
        typer.echo(f"wrote the results section of {readme}")
    if ship is not None:
        for name, path, record in ship_best(found, ship):
            figures = f"val return MSE {record['val_return_mse']:.4g}"
            if record.get("val_reward_mse") is not None:
                figures += f", reward MSE {record['val_reward_mse']:.4g}"
            typer.echo(
                f"shipped {name} v{record['version']} (repeat {record['repeat']}, {figures}; "
                f"{record['selected_by']}) → {path}"
            )
