"""``spectator tasks``: create, list and show the tasks of a running server.

A task names what a reward model observes (D observations per step, optionally named);
the built-in tasks are the library's, and a user task is created here (or with
``RewardClient.create_task``) before episodes and return labels of it can be stored
(docs/guide/client.md, "Tasks, episodes and labels"). Talks to ``--url`` (default
``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``) through ``spectator.client.RewardClient``.

Exit status: 0 on success; 2 for a usage error or a request the server refuses (a taken
name: 409, an unknown task: 404, a missing token: 401); 1 when the server cannot be reached
or fails (5xx).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, NoReturn, TypeVar

import typer

if TYPE_CHECKING:
    from spectator.client import RewardClient

__all__ = ["app", "make_client"]

T = TypeVar("T")

app = typer.Typer(
    help="Create and inspect the tasks of a running server (what a reward model observes).",
    no_args_is_help=True,
)

UrlOption = Annotated[
    str | None,
    typer.Option(
        "--url",
        envvar="SPECTATOR_URL",
        help="The server (default: $SPECTATOR_URL, else http://127.0.0.1:8000).",
    ),
]
TokenOption = Annotated[
    str | None,
    typer.Option(
        "--token",
        envvar="SPECTATOR_TOKEN",
        help="Bearer token; creating a task needs an admin token where tokens are configured.",
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON.")]


def make_client(url: str | None, token: str | None) -> RewardClient:
    """The client the verbs talk through (tests replace this factory)."""
    from spectator.client import RewardClient

    return RewardClient(url, token=token, retries=1)


def _fail(message: str, code: int) -> NoReturn:
    typer.secho(f"error: {' '.join(message.split())}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _talk(url: str | None, token: str | None, call: Callable[[RewardClient], T]) -> T:
    """``call(client)``, its errors as one line and an exit status."""
    from spectator.client import APIError, RequestError, TransportError

    client = make_client(url, token)
    try:
        return call(client)
    except TransportError as exc:
        _fail(str(exc), 1)
    except RequestError as exc:
        _fail(str(exc), 2)
    except APIError as exc:
        _fail(f"the server at {client.base_url} failed: {exc}", 1)
    finally:
        client.close()


def _observation(task: dict[str, Any]) -> str:
    names = task.get("obs_names")
    return f"{task.get('obs_dim')}" + (f": [{', '.join(names)}]" if names else "")


def _labels(task: dict[str, Any]) -> str:
    labels = task.get("labels")
    if not isinstance(labels, dict) or not labels:
        return "0"
    return ", ".join(f"{kind} {n}" for kind, n in sorted(labels.items()))


@app.command("create")
def create(
    name: Annotated[
        str,
        typer.Argument(
            help="The task's name: a lowercase letter, then letters, digits or _ (64 at most)."
        ),
    ],
    obs_dim: Annotated[
        int, typer.Option("--obs-dim", min=1, max=4096, help="Observations per step (D).")
    ],
    obs_names: Annotated[
        str | None,
        typer.Option("--obs-names", help="D comma-separated names of the observations, a,b,c."),
    ] = None,
    description: Annotated[
        str | None, typer.Option("--description", help="What the task is (free text).")
    ] = None,
    url: UrlOption = None,
    token: TokenOption = None,
) -> None:
    """Create a user task; creating the same spec again is not an error."""
    names: list[str] | None = None
    if obs_names is not None:
        names = [n.strip() for n in obs_names.split(",")]
        if any(not n for n in names) or len(set(names)) != len(names):
            _fail(f"--obs-names must be unique non-empty names, got {obs_names!r}", 2)
        if len(names) != obs_dim:
            _fail(f"--obs-names gives {len(names)} names for --obs-dim {obs_dim}", 2)

    def run(client: RewardClient) -> tuple[bool, dict[str, Any]]:
        from spectator.client import NotFound

        try:
            client.task(name)
            existed = True
        except NotFound:
            existed = False
        made = client.create_task(name, obs_dim, obs_names=names, description=description)
        return existed, made

    existed, task = _talk(url, token, run)
    verb = "task {} exists with this spec" if existed else "created task {}"
    typer.echo(f"{verb.format(task.get('name', name))}: observation {_observation(task)}")


@app.command("list")
def list_tasks(
    url: UrlOption = None, token: TokenOption = None, as_json: JsonOption = False
) -> None:
    """The server's tasks: the built-in ones first, then the user's by name."""
    found = _talk(url, token, lambda client: client.tasks())
    if as_json:
        typer.echo(json.dumps(found, indent=2))
        return
    if not found:
        typer.echo("no tasks")
        return
    rows = [
        (
            str(t.get("name")),
            "built-in" if t.get("builtin") else "user",
            _observation(t),
            str(t.get("episodes", "-")),
            _labels(t) if "labels" in t else "-",
        )
        for t in found
    ]
    head = ("name", "kind", "observation", "episodes", "labels")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for row in [head, *rows]:
        typer.echo("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())


@app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="The task's name.")],
    url: UrlOption = None,
    token: TokenOption = None,
    as_json: JsonOption = False,
) -> None:
    """One task: its observations, stored episodes, labels and served models."""
    task = _talk(url, token, lambda client: client.task(name))
    if as_json:
        typer.echo(json.dumps(task, indent=2))
        return
    rows = [
        ("name", str(task.get("name", name))),
        ("kind", "built-in" if task.get("builtin") else "user"),
        ("observation", _observation(task)),
        ("description", str(task.get("description") or "-")),
        ("episodes", str(task.get("episodes", 0))),
        ("labels", _labels(task)),
    ]
    ratings = task.get("ratings")
    if isinstance(ratings, dict) and any(ratings.values()):  # per level, worst first
        rows.append(("ratings", ", ".join(f"{level} {n}" for level, n in ratings.items())))
    rows.append(("models", ", ".join(task.get("models") or []) or "-"))
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        typer.echo(f"{key:<{width}}  {value}")
