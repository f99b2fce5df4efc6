"""``POST /v1/rewards``: stateless scoring of whole trajectories (offline relabelling).

Each trajectory is scored from the learnt initial state by the batched forward of the
torch model; the results equal streaming the same observations through a session (to
float32 rounding; tested). Large requests run in a worker thread so that the event loop
keeps answering steps meanwhile.
"""

from __future__ import annotations

import asyncio

import numpy as np
from fastapi import APIRouter, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, read_json
from spectator.service.api.deps import ResolverDep, SettingsDep
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem, RewardsRequest, RewardsResponse
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["rewards"])

# Below this many steps the forward takes well under a millisecond: run it inline.
_INLINE_STEPS = 4096


@router.post(
    "/rewards",
    response_model=RewardsResponse,
    summary="Score whole trajectories without a session",
    openapi_extra=body_doc(RewardsRequest),
    responses={
        404: {"model": Problem, "description": "Unknown model"},
        410: {
            "model": Problem,
            "description": "Version retired, or its file now holds other weights (refused)",
        },
        422: {"model": Problem, "description": "Bad observations or too many trajectories"},
    },
)
async def score(request: Request, resolver: ResolverDep, settings: SettingsDep) -> Response:
    body = await read_json(request, RewardsRequest)
    served = await resolver.resolve(body.model, body.version)
    count = len(body.trajectories)
    if count > settings.max_trajectories:
        raise ProblemError(
            "too-many-trajectories",
            f"{count} trajectories in one request; the limit is {settings.max_trajectories}: "
            "split them over several requests",
            limit=settings.max_trajectories,
        )
    total = sum(len(t) for t in body.trajectories)
    if total > settings.max_scored_steps:
        raise ProblemError(
            "too-many-steps",
            f"{total} steps in one request; the limit is {settings.max_scored_steps}: split "
            "the trajectories over several requests",
            limit=settings.max_scored_steps,
        )
    arrays: list[F32] = [
        served.observations(t, f"trajectories[{i}]")
        if t
        else np.zeros((0, served.obs_dim), np.float32)
        for i, t in enumerate(body.trajectories)
    ]
    if total > _INLINE_STEPS:
        predictions = await asyncio.to_thread(served.score, arrays)
    else:
        predictions = served.score(arrays)
    for i, p in enumerate(predictions):
        finite = served.finite_rows(p.rewards, p.hidden)
        if not finite.all():
            raise served.out_of_range(f"trajectories[{i}][{int(np.argmin(finite))}]")
        if not np.isfinite(p.returns):
            raise served.out_of_range(f"trajectories[{i}]")
    return json_response(
        {
            "model": served.name,
            "version": served.version,
            "rewards": [np.ascontiguousarray(p.rewards) for p in predictions],
            "returns": [np.float32(p.returns) for p in predictions],
            "hidden": [np.ascontiguousarray(p.hidden) for p in predictions],
        }
    )
