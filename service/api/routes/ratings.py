"""Ratings: ``POST /v1/ratings``, an ordinal rating of an episode of a task on the task's
scale (``PUT /v1/tasks/{name}/scale``; bad, neutral, good by default), or a batch of them
(``{"ratings": […]}``, answered per item).

The episode is a stored one (``episode_id``) or comes along (``observations``, stored with
the rating). An episode has one rating: a newly stored one answers 201, the same rating and
source again 200 with ``duplicate: true``, another 409 ``rating-conflict``; a rating that is
not a level of the scale (by name or index) is a 422 ``rating-out-of-scale``. Writes need a
token whenever tokens are configured (as label writes); every answer comes after the commit.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, json_object, parse_json, read_body
from spectator.service.api.deps import AdminAuth
from spectator.service.api.outcomes import batch_answer, outcome_body
from spectator.service.api.responses import json_response
from spectator.service.api.routes.preferences import FeedbackDep
from spectator.service.api.schemas import Problem, RatingBatchAnswer
from spectator.service.labels.feedback_schemas import (
    RatingBatchRequest,
    RatingInfo,
    RatingRequest,
    RatingSubmission,
)

__all__ = ["router"]

router = APIRouter(tags=["labels"])

_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {
        "model": RatingInfo | RatingBatchAnswer,
        "description": "A repeat of a stored rating (stored once), or a batch's answers",
    },
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    404: {"model": Problem, "description": "Unknown task, or an episode id not stored"},
    409: {"model": Problem, "description": "The episode is rated otherwise already"},
    422: {
        "model": Problem,
        "description": "Bad observations, a rating off the scale, or an episode of another task",
    },
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


@router.post(
    "/v1/ratings",
    status_code=201,
    response_model=RatingInfo,
    summary="Store an ordinal rating of an episode of a task, on the task's scale",
    openapi_extra=body_doc(RatingSubmission),
    responses=_ANSWERS,
    dependencies=[AdminAuth],
)
async def submit_rating(request: Request, feedback: FeedbackDep) -> Response:
    raw = await read_body(request)
    members = json_object(raw)
    if members is not None and "ratings" in members:
        batch = parse_json(raw, RatingBatchRequest)
        return json_response(batch_answer(await feedback.rate_batch(batch.ratings)))
    written = await feedback.rate(parse_json(raw, RatingRequest))
    return json_response(outcome_body(written), 201 if written.created else 200)
