"""``GET /v1/models/{name}/probe``: what a served model learnt, as numbers (Early et al.
2022, appendix G), for the page at ``/ui`` to draw.

The reward maps per hidden context and the hidden state along scripted trajectories that
``spectator probe`` draws as PNGs, computed live on the served version
(:mod:`spectator.service.ui.probe`). ``name`` may pin a version (``key-csc@2``). The work,
a few hundred model steps and a 1,681-point grid step per context, runs in the
large-request thread (:mod:`spectator.service.offload`), so the event loop keeps answering
steps meanwhile. A read, with the same token rule as ``GET /v1/models``.
"""

from __future__ import annotations

from typing import Annotated

import torch
from fastapi import APIRouter, Path
from starlette.responses import Response

from spectator.labelstore import model_task
from spectator.service.api.deps import ResolverDep, SettingsDep
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem
from spectator.service.offload import in_thread
from spectator.service.served_model import ServedModel
from spectator.service.settings import Settings
from spectator.service.ui.probe import probe_model

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["models"])


def _probe(served: ServedModel, settings: Settings) -> Response:
    if torch.get_num_threads() != settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)  # OpenMP's count is per thread
    task = str(served.checkpoint.metadata.get("task") or model_task(served.name))
    return json_response(probe_model(served, task), chunked=True)


@router.get(
    "/models/{name}/probe",
    summary="Reward maps per hidden context and hidden-state trajectories of a model",
    responses={
        404: {"model": Problem, "description": "Unknown model or version"},
        410: {"model": Problem, "description": "Version retired"},
        422: {"model": Problem, "description": "Bad name, or a task without scripted probes"},
    },
)
async def probe(
    resolver: ResolverDep, settings: SettingsDep, name: Annotated[str, Path(max_length=200)]
) -> Response:
    served = await resolver.resolve(name)
    return await in_thread(_probe, served, settings)
