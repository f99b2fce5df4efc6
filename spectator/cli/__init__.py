"""The ``spectator`` console script: registers each verb's typer app."""

from __future__ import annotations

import typer

from spectator import __version__
from spectator.cli.data_cmd import app as data_app
from spectator.cli.evaluate_cmd import evaluate
from spectator.cli.labels_cmd import app as labels_app
from spectator.cli.loop_cmd import loop
from spectator.cli.models_cmd import app as models_app
from spectator.cli.probe_cmd import probe
from spectator.cli.retrain_cmd import retrain
from spectator.cli.serve_cmd import serve
from spectator.cli.tasks_cmd import app as tasks_app
from spectator.cli.train_cmd import pending, train

__all__ = ["app", "main"]

app = typer.Typer(
    name="spectator",
    help=(
        "Learn non-Markovian reward models from trajectory return labels and serve them "
        "to RL agents over HTTP."
    ),
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    add_completion=False,
)
app.add_typer(models_app, name="models")
app.add_typer(data_app, name="data")
app.add_typer(labels_app, name="labels")
app.add_typer(tasks_app, name="tasks")
app.command("serve")(serve)
app.command("train")(train)
app.command("pending")(pending)
app.command("evaluate")(evaluate)
app.command("probe")(probe)
app.command("retrain")(retrain)
app.command("loop")(loop)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"spectator {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version."
    ),
) -> None:
    """Learn non-Markovian reward models from trajectory return labels and serve them."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
