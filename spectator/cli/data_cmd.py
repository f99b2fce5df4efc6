"""``spectator data``: generate the class-balanced MIL datasets and describe them."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, NoReturn

import typer

__all__ = ["app"]

app = typer.Typer(
    help=(
        "Generate and inspect the MIL datasets: bags of states labelled with their oracle "
        "return (toy sets, the 2D navigation tasks, Lunar Lander)."
    ),
    no_args_is_help=True,
)

_TASKS_HELP = (
    "toggle_switch, push_switch, dial (toy bags); timer, moving, key, charger (2D "
    "navigation, random actions); lunar_lander (scripted pilots)"
)


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _check_writable(path: Path) -> None:
    """Fails now, not after a long generation, if ``path`` cannot be written."""
    if path.suffix != ".npz":
        _fail(f"--out must name a .npz file, got {path}")
    if path.is_dir():
        _fail(f"--out {path} is a directory; name a file such as {path / 'dataset.npz'}")
    probe = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb"):
            pass
        probe.unlink()
    except OSError as exc:
        _fail(f"cannot write {path}: {exc.strerror or exc}")


_GENERATE_HELP = (
    "Generate one task's dataset.\n\n"
    "2D tasks keep uniform-random-action trajectories while their outcome class is under its "
    "cap (Early et al. 2022, appendix E.2); Lunar Lander flies scripted pilots aimed at its "
    "nine outcome classes (cap 0.2 each); toy sets draw bags of 10 to 20 instances "
    "(appendix D.1).\n\n"
    "Writes a compressed .npz (observations, per-step oracle rewards and hidden states, "
    "returns, lengths, outcome classes) and a .json sidecar (generator config, seed, code "
    "revision, class histogram, return statistics). The 2D tasks take about half a minute "
    "each, Lunar Lander several minutes."
)


@app.command("generate", help=_GENERATE_HELP)
def generate(
    task: Annotated[str, typer.Argument(help=f"The task: {_TASKS_HELP}.", show_default=False)],
    bags: Annotated[
        int | None,
        typer.Option(
            "--bags",
            "-n",
            help="How many bags to keep. Default: the paper's size (5000; Lunar Lander 9762).",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option("--seed", "-s", help="Seed; the same seed gives the same data.")
    ] = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Output .npz (a .json sidecar is written beside it). Default: data/<task>.npz.",
            show_default=False,
        ),
    ] = None,
    text_variant: Annotated[
        bool,
        typer.Option(
            "--text-variant",
            help=(
                "Toy tasks only: follow the text of Early et al. 2022, appendix D.1, where it "
                "differs from the original data (push switch pays while off, dial pays d·v, "
                "toggle bags start off)."
            ),
        ),
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Generate one task's dataset (see ``_GENERATE_HELP``)."""
    from spectator.tasks.registry import UnknownTaskError, get_task

    try:
        spec = get_task(task)
    except UnknownTaskError as exc:
        _fail(str(exc))
    if bags is not None and bags < 1:
        _fail(f"--bags must be a positive number of bags, got {bags}")
    if text_variant and spec.preset != "toy":
        _fail(f"--text-variant applies to the toy tasks only, not {task}")
    n_bags = spec.default_bags if bags is None else bags
    path = out if out is not None else Path("data") / f"{spec.name}.npz"
    _check_writable(path)

    from tqdm import tqdm

    from spectator.training.datasets import GenerationError, generate_dataset, save_dataset

    started = time.perf_counter()
    with tqdm(total=n_bags, desc=task, unit="bag", disable=quiet, dynamic_ncols=True) as bar:

        def on_progress(kept: int, simulated: int) -> None:
            bar.update(kept)
            bar.set_postfix(simulated=f"{simulated:,}", refresh=False)

        try:
            dataset = generate_dataset(
                task, n_bags, seed=seed, text_variant=text_variant, on_progress=on_progress
            )
        except GenerationError as exc:
            _fail(str(exc), code=1)
        except KeyboardInterrupt:
            _fail("interrupted; nothing was written", code=130)
    save_dataset(dataset, path)
    elapsed = time.perf_counter() - started
    n_classes = len(dataset.class_counts())
    typer.echo(
        f"wrote {path} and {path.with_suffix('.json')}: {len(dataset)} bags, "
        f"{n_classes} outcome class{'es' if n_classes != 1 else ''}, "
        f"return mean {dataset.returns.mean():.4g} (std {dataset.returns.std():.4g}), "
        f"in {elapsed:.1f} s"
    )


@app.command("describe")
def describe(
    path: Annotated[Path, typer.Argument(help="A dataset .npz written by `data generate`.")],
    top: Annotated[
        int, typer.Option("--top", help="Classes listed for tasks with many classes.")
    ] = 10,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the full metadata as JSON.")
    ] = False,
) -> None:
    """Print a dataset's size, generator, return statistics and class histogram."""
    from spectator.training.datasets import DatasetError, format_summary, load_dataset

    try:
        dataset = load_dataset(path)
    except DatasetError as exc:
        _fail(str(exc), code=1)
    if as_json:
        typer.echo(json.dumps(dict(dataset.metadata), indent=2, sort_keys=True))
        return
    typer.echo(f"file        {path}")
    typer.echo(format_summary(dataset, top=top))
