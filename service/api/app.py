"""The application factory :func:`create_app` and its lifespan.

``create_app(settings)`` wires the registry, the session store, the service and the routers
into a FastAPI app; with no argument it reads :class:`Settings` from the environment once
(that is how ``uvicorn --factory spectator.service.api.app:create_app`` and each worker of
``spectator serve --workers N`` build it).

The lifespan loads the checkpoints in a worker thread while the server already answers
(``/readyz`` is 503 until they are loaded; an empty directory is logged, not fatal), then
runs two background loops: one rescans the directory every ``poll_interval_s``, one
sweeps idle sessions out of the in-memory store (recorded ones become stored episodes, as
deleted ones do: ``SessionService.on_ended`` is the episode intake's). The label store
(``label_store``) makes no connection until the first label call, so a label database that
is down never stops the server from serving rewards; the lifespan closes its connections on
shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Any

import torch
from fastapi import FastAPI
from starlette.applications import Starlette
from starlette.types import Receive, Scope, Send

from spectator import __version__
from spectator.service.api.deps import AdminAuth, ClientAuth
from spectator.service.api.errors import install_error_handlers
from spectator.service.api.fast_steps import FastSteps
from spectator.service.api.middleware import (
    BodyLimitMiddleware,
    HeadMiddleware,
    MetricsMiddleware,
)
from spectator.service.api.openapi_doc import finish_openapi
from spectator.service.api.routes import (
    admin,
    browse,
    episodes,
    health,
    labels,
    loops,
    models,
    preferences,
    probes,
    queries,
    ratings,
    rewards,
    sessions,
    steps,
    tasks,
)
from spectator.service.api.state import AppState
from spectator.service.labels.episode_intake import EpisodeService
from spectator.service.labels.episode_reads import EpisodeReads
from spectator.service.labels.episode_store import EpisodeStore
from spectator.service.labels.feedback_intake import FeedbackService
from spectator.service.labels.feedback_store import FeedbackStore
from spectator.service.labels.label_intake import LabelService
from spectator.service.labels.label_store import LabelStore
from spectator.service.labels.queries import QueryService
from spectator.service.labels.query_store import QueryStore
from spectator.service.labels.task_intake import TaskService
from spectator.service.labels.task_store import TaskStore
from spectator.service.session_store import StoreUnavailableError
from spectator.service.settings import Settings
from spectator.service.ui.loops import LoopFolders
from spectator.service.ui.pages import page_router, session_router

__all__ = ["create_app"]

log = logging.getLogger(__name__)


async def _initial_load(state: AppState) -> None:
    directory = state.settings.models_dir
    report = await state.registry.refresh()
    state.metrics.models_loaded.set(len(state.registry))
    if not directory.is_dir():
        log.warning("models directory %s does not exist: serving no models", directory)
    elif not len(state.registry):
        log.warning(
            "no checkpoints under %s: serving no models until some appear (layout: "
            "<dir>/<task>-<arch>/v<version>.safetensors)",
            directory,
        )
    else:
        log.info(
            "serving %d models (%d versions) from %s", report.models, report.versions, directory
        )


async def _every(seconds: float, job: Callable[[], Coroutine[Any, Any, None]], what: str) -> None:
    while True:
        await asyncio.sleep(seconds)
        try:
            await job()
        except StoreUnavailableError as exc:
            log.warning("%s: %s", what, exc)
        except Exception:
            log.exception("%s failed", what)


def _limit_torch_threads(threads: int) -> None:
    """``threads`` torch threads in the event loop's thread and in every worker thread.

    OpenMP keeps its thread count per thread, so ``torch.set_num_threads`` in the event
    loop does not reach the threads ``asyncio.to_thread`` runs on (checkpoint loading,
    large ``/v1/rewards`` calls): they ran with one OpenMP thread per core. On a loaded
    machine such a team's barriers crawled: a 5,000-step ``/v1/rewards`` call took over 15 s
    instead of 5 ms, and a shutdown waiting on such a thread looked hung (the rare
    TestClient teardown hang of tests/service/conftest.py; tests/service/test_service_threads.py).
    """
    torch.set_num_threads(threads)
    executor = ThreadPoolExecutor(
        thread_name_prefix="spectator",
        initializer=torch.set_num_threads,
        initargs=(threads,),
    )
    asyncio.get_running_loop().set_default_executor(executor)


def _lifespan(
    state: AppState, label_service: LabelService, episode_service: EpisodeService
) -> Callable[[FastAPI], Any]:
    settings = state.settings

    async def poll() -> None:
        report = await state.registry.refresh()
        state.metrics.models_loaded.set(len(state.registry))
        if report.added or report.retired:
            log.info("models rescanned: added %s, retired %s", report.added, report.retired)

    async def sweep() -> None:
        await episode_service.retry_pending()
        expired = await state.sessions.sweep()
        if expired:
            state.metrics.sessions_closed.labels("expired").inc(expired)
            log.info("%d idle sessions expired", expired)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        _limit_torch_threads(settings.torch_threads)
        log.info(
            "spectator service %s: models from %s, sessions in %s (ttl %g s, limit %d)",
            __version__,
            settings.models_dir,
            settings.redacted_store(),
            settings.session_ttl_s,
            settings.max_sessions,
        )
        log.info("labels in %s", settings.redacted_label_store())
        if not settings.api_tokens and settings.host not in ("127.0.0.1", "localhost", "::1"):
            log.warning("bound to %s without API tokens: admin calls are open", settings.host)
        tasks = [asyncio.create_task(_initial_load(state), name="spectator-load")]
        if settings.poll_interval_s > 0:
            tasks.append(asyncio.create_task(_every(settings.poll_interval_s, poll, "model poll")))
        sweep_every = min(max(settings.session_ttl_s / 10, 0.05), 30.0)
        tasks.append(asyncio.create_task(_every(sweep_every, sweep, "session sweep")))
        try:
            yield
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            with contextlib.suppress(Exception):
                await sweep()  # recorded sessions that expired since the last sweep
            await state.store.close()
            await asyncio.to_thread(label_service.store.close)

    return lifespan


def _document_errors(app: FastAPI) -> None:
    original = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = finish_openapi(original())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


class _ServiceApp(FastAPI):
    """The FastAPI app, with the per-step requests (``POST …/steps``) handed straight to its
    Starlette stack, where :class:`FastSteps` answers them: FastAPI's own ``__call__`` asks,
    on every request, whether OpenTelemetry has a tracer, meter or logger provider (three
    lookups in ``os.environ`` and the providers', 5–9 µs, a few percent of a one-step
    request's server time). The fast path answers those requests before any route, so
    FastAPI's native telemetry, when configured, sees every other request, and not these
    (as before: they were never routed). Lifespan and everything else go through FastAPI."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] == "http"
            and scope["method"] == "POST"
            and scope["path"].endswith("/steps")
            and not self.root_path
        ):
            await Starlette.__call__(self, scope, receive, send)
            return
        await super().__call__(scope, receive, send)


def create_app(
    settings: Settings | None = None, *, clock: Callable[[], float] = time.time
) -> FastAPI:
    """The reward service as an ASGI app.

    Args:
        settings: the configuration; read from ``SPECTATOR_*`` variables when omitted.
        clock: the time source for session expiry (tests pass a fake one).
    """
    settings = settings if settings is not None else Settings()
    state = AppState.build(settings, clock)
    label_store = LabelStore(settings.label_store, clock)
    label_service = LabelService(
        settings, label_store, state.resolver, state.sessions, state.metrics
    )
    episode_store = EpisodeStore(label_store)
    feedback_store = FeedbackStore(label_store)
    task_service = TaskService(
        TaskStore(label_store), episode_store, state.registry, feedback_store
    )
    episode_service = EpisodeService(
        settings, task_service, episode_store, label_service, state.metrics
    )
    feedback_service = FeedbackService(task_service, episode_service, feedback_store, state.metrics)
    query_service = QueryService(settings, task_service, QueryStore(label_store), state.resolver)
    # A record: true session becomes a stored episode when it is deleted or expires.
    state.sessions.on_ended = episode_service.store_sessions
    app = _ServiceApp(
        title="Spectator reward service",
        version=__version__,
        summary="Per-step rewards and hidden states from non-Markovian MIL reward models.",
        lifespan=_lifespan(state, label_service, episode_service),
    )
    app.state.spectator = state
    app.state.labels = label_service
    app.state.tasks = task_service
    app.state.episodes = episode_service
    app.state.feedback = feedback_service
    app.state.queries = query_service
    app.state.episode_reads = EpisodeReads(label_store)
    app.state.loops = LoopFolders(settings.loops)  # the page's loop view (docs/guide/ui.md)
    install_error_handlers(app, state.metrics)
    data_auth = [ClientAuth] if settings.api_tokens and settings.auth_scope == "all" else []
    # Per-step routes first: routes are matched in order, and each miss costs a few µs.
    # They check their token themselves (DirectRoute runs no dependencies).
    app.include_router(steps.router)
    for module in (sessions, rewards, models, probes):
        app.include_router(module.router, dependencies=data_auth)
    # Label, task and episode writes need a token whenever tokens are set; each route
    # declares its own check.
    for module in (labels, tasks, episodes, preferences, ratings, queries, browse, loops):
        app.include_router(module.router)
    app.include_router(admin.router)
    app.include_router(health.router)
    # The page for people (/ui): its login check needs a token whenever tokens are set; its
    # files hold no data and are open (docs/guide/ui.md).
    app.include_router(session_router(), dependencies=[AdminAuth])
    app.include_router(page_router())
    _document_errors(app)
    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        on_reject=state.metrics.errors.labels("body-too-large").inc,
    )
    app.add_middleware(HeadMiddleware, router=app.router)
    app.add_middleware(MetricsMiddleware, metrics=state.metrics)
    # Outermost: the per-step routes answered in front of the stack (fast_steps.py).
    app.add_middleware(FastSteps, state=state)
    return app
