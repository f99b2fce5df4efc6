"""``spectator serve``: run the reward service under uvicorn.

Options given on the command line override the ``SPECTATOR_*`` environment; everything else
(limits, tokens, TTL, micro-batching, the header timeout) is set through the environment, as
docs/guide/service.md lists. The service (and torch) is imported only when the command runs, so
``spectator --help`` stays fast.
"""

from __future__ import annotations

import copy
import functools
import gc
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

if TYPE_CHECKING:
    import asyncio

__all__ = ["SWITCH_INTERVAL_S", "create_app", "serve"]

#: The interpreter's switch interval in a worker (Python's default is 5 ms): how long a
#: large request's thread may keep the GIL while the event loop waits for it. Each time the
#: loop comes back from waiting for sockets it needs the GIL again, several times per
#: request: at 5 ms a one-step request beside a large one took tens of milliseconds
#: (docs/guide/reliability.md, "Event loop under large requests").
SWITCH_INTERVAL_S = 0.0005


def create_app() -> Any:
    """The app factory a worker runs: the service's app, with the worker's switch interval
    set first (in the worker, not in the command's process, so it holds for every worker),
    and every object alive once it is built moved out of the garbage collector's reach.

    ``gc.freeze()``: the imports (torch, numpy, FastAPI, pydantic) leave about 250,000
    objects that live as long as the worker, and a full collection walked them all: 114 ms
    on the loop, or on whichever thread allocated, every so often under large requests,
    whose parsed bodies are many lists.
    """
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    from spectator.service.api.app import create_app as service_app

    app = service_app()
    gc.collect()
    gc.freeze()
    return app


def _log_config(level: str) -> dict[str, Any]:
    """uvicorn's logging config plus our packages' loggers (workers apply it on start)."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    for name in ("spectator.service", "spectator.models"):
        config["loggers"][name] = {
            "handlers": ["default"],
            "level": level.upper(),
            "propagate": False,
        }
    return config


def serve(
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            help="Directory of *.safetensors checkpoints (default: the shipped ones).",
            file_okay=False,
        ),
    ] = None,
    host: Annotated[str | None, typer.Option(help="Bind address (default: 127.0.0.1).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (default: 8000).")] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Worker processes (default: 1); more than one needs the Redis store."),
    ] = None,
    store: Annotated[
        str | None,
        typer.Option(
            help="Session store: 'memory' (the default) or a Redis URL (redis://host:6379/0)."
        ),
    ] = None,
    log_level: Annotated[
        str | None, typer.Option(help="critical, error, warning, info, debug.")
    ] = None,
    access_log: Annotated[
        bool | None,
        typer.Option(
            "--access-log/--no-access-log", help="uvicorn's per-request log (default: off)."
        ),
    ] = None,
    loop: Annotated[
        list[Path] | None,
        typer.Option(
            "--loop",
            metavar="DIR",
            help="A folder of an online loop (spectator loop --dir) to show on the page's "
            "loop view (/ui#/loops) and at GET /v1/loops; repeat for more.",
            file_okay=False,
        ),
    ] = None,
) -> None:
    """Serve reward models over HTTP (API docs at /docs once it runs)."""
    overrides = {
        "MODELS_DIR": str(models.resolve()) if models is not None else None,
        "HOST": host,
        "PORT": None if port is None else str(port),
        "WORKERS": None if workers is None else str(workers),
        "SESSION_STORE": store,
        "LOG_LEVEL": log_level,
        "ACCESS_LOG": None if access_log is None else str(access_log).lower(),
        "LOOPS": None if not loop else os.pathsep.join(str(p.resolve()) for p in loop),
    }
    for key, value in overrides.items():
        if value is not None:
            # Through the environment, so every worker process builds the same Settings.
            os.environ[f"SPECTATOR_{key}"] = value

    import uvicorn
    from pydantic import ValidationError

    from spectator.service.api.middleware import HeaderTimeoutProtocol
    from spectator.service.settings import Settings

    try:
        settings = Settings()
    except ValidationError as exc:
        for error in exc.errors():
            field = ".".join(str(p) for p in error["loc"])
            typer.secho(f"error: SPECTATOR_{field.upper()}: {error['msg']}", fg="red", err=True)
        raise typer.Exit(2) from None
    if settings.workers > 1 and not settings.uses_redis:
        typer.secho(
            "error: --workers > 1 needs a shared session store: with the in-memory store each "
            "worker would know only its own sessions. Pass --store redis://127.0.0.1:6379/0 "
            "(or set SPECTATOR_SESSION_STORE).",
            fg="red",
            err=True,
        )
        raise typer.Exit(2)
    uvicorn.run(
        "spectator.cli.serve_cmd:create_app",
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        log_config=_log_config(settings.log_level),
        access_log=settings.access_log,
        server_header=False,
        timeout_graceful_shutdown=5,
        # uvicorn's protocol, closing connections whose request headers are too slow; a
        # partial (not a subclass per value) pickles for the worker processes.
        http=cast(
            "type[asyncio.Protocol]",
            functools.partial(HeaderTimeoutProtocol, header_timeout_s=settings.header_timeout_s),
        ),
    )
