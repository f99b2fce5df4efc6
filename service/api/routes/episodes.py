"""Episodes: ``POST /v1/episodes``, one trajectory of a task or a batch of them, stored
without a label (a return can come later: ``POST /v1/labels {episode_id, return}``).

A newly stored episode answers 201; the same ``episode_id`` with the same observations 200
with ``duplicate: true``; with others 409 ``episode-conflict``. A batch
(``{"episodes": […]}``, up to 1000) answers 200 with each item's answer or problem, and
``errors``: a bad item stores nothing of itself, the others are stored, and a retried batch
is stored once. Writes need a token whenever tokens are configured; every answer comes after
the commit.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, json_object, parse_json, read_body
from spectator.service.api.deps import AdminAuth
from spectator.service.api.outcomes import batch_answer, outcome_body
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import EpisodeBatchAnswer, Problem
from spectator.service.labels.episode_intake import EpisodeService
from spectator.service.labels.episode_schemas import (
    EpisodeBatchRequest,
    EpisodeInfo,
    EpisodeRequest,
    EpisodeSubmission,
)

__all__ = ["router"]


async def get_episodes(request: Request) -> EpisodeService:
    service: EpisodeService = request.app.state.episodes
    return service


EpisodesDep = Annotated[EpisodeService, Depends(get_episodes)]

router = APIRouter(tags=["episodes"])

_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {
        "model": EpisodeInfo | EpisodeBatchAnswer,
        "description": "A repeat of a stored episode (stored once), or a batch's answers",
    },
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    404: {"model": Problem, "description": "Unknown task"},
    409: {"model": Problem, "description": "episode_id stored with other observations"},
    422: {"model": Problem, "description": "Bad observations or length"},
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


@router.post(
    "/v1/episodes",
    status_code=201,
    response_model=EpisodeInfo,
    summary="Store trajectories of a task, to be labelled later",
    openapi_extra=body_doc(EpisodeSubmission),
    responses=_ANSWERS,
    dependencies=[AdminAuth],
)
async def add_episodes(request: Request, episodes: EpisodesDep) -> Response:
    raw = await read_body(request)
    members = json_object(raw)
    if members is not None and "episodes" in members:
        batch = parse_json(raw, EpisodeBatchRequest)
        return json_response(batch_answer(await episodes.add_batch(batch.episodes)))
    written = await episodes.add(parse_json(raw, EpisodeRequest))
    return json_response(outcome_body(written), 201 if written.created else 200)
