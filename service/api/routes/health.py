"""``GET /healthz`` (the process answers), ``GET /readyz`` (models loaded, store reachable)
and ``GET /metrics`` (Prometheus text format)."""

from __future__ import annotations

import contextlib
import os

from fastapi import APIRouter
from starlette.responses import Response

from spectator.service.api.deps import StateDep
from spectator.service.api.responses import json_response, problem_response
from spectator.service.api.schemas import Problem
from spectator.service.metrics import CONTENT_TYPE_LATEST
from spectator.service.problem import ProblemError
from spectator.service.session_store import StoreUnavailableError

__all__ = ["router"]

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the process answers")
async def healthz() -> Response:
    return json_response({"status": "ok", "pid": os.getpid()})


@router.get(
    "/readyz",
    summary="Readiness: models loaded and session store reachable",
    responses={503: {"model": Problem, "description": "Not ready yet"}},
)
async def readyz(state: StateDep) -> Response:
    if not state.registry.loaded:
        return problem_response(
            ProblemError(
                "models-loading",
                f"loading checkpoints from {state.settings.models_dir}",
                headers={"Retry-After": "1"},
            ),
            "/readyz",
        )
    try:
        await state.store.ping()
    except StoreUnavailableError as exc:
        return problem_response(state.sessions.unavailable(exc), "/readyz")
    body = {
        "status": "ready",
        "models": len(state.registry.names()),
        "versions": len(state.registry),
        "store": state.store.kind,
    }
    if not len(state.registry):
        body["warning"] = f"no checkpoints found under {state.settings.models_dir}"
    return json_response(body)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(state: StateDep) -> Response:
    with contextlib.suppress(StoreUnavailableError):
        state.metrics.sessions_active.set(await state.store.count())
        state.metrics.session_bytes.set(await state.store.used_bytes())
    state.metrics.models_loaded.set(len(state.registry))
    return Response(state.metrics.render(), media_type=CONTENT_TYPE_LATEST)
