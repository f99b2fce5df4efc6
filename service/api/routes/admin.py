"""``POST /v1/admin/reload``: rescan the models directory now (needs a token when tokens are
configured). Each worker also rescans every ``poll_interval_s`` on its own; with several
workers this call reaches one of them, and the others catch up at their next poll or at the
first request for a version they have not seen. ``errors`` names the files that failed to
load in this scan, and every file refused for holding other weights than its version was
first served with (a version is bound to its first weights on every worker:
spectator.service.registry)."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter
from starlette.responses import Response

from spectator.service.api.deps import AdminAuth, MetricsDep, RegistryDep
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem, ReloadReport

__all__ = ["router"]

router = APIRouter(prefix="/v1/admin", tags=["admin"], dependencies=[AdminAuth])


@router.post(
    "/reload",
    response_model=ReloadReport,
    summary="Rescan the models directory",
    responses={401: {"model": Problem, "description": "Token missing or wrong"}},
)
async def reload(registry: RegistryDep, metrics: MetricsDep) -> Response:
    report = await registry.refresh()
    metrics.models_loaded.set(len(registry))
    return json_response(asdict(report))
