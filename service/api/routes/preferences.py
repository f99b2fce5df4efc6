"""Preferences: ``POST /v1/preferences``, one pairwise preference between two episodes of a
task, or a batch of them (``{"preferences": […]}``, answered per item).

``a`` and ``b`` are each a stored episode's id or the episode itself (its observations,
stored with the preference under an id made from its digest). A newly stored preference
answers 201; a repeat (same ``preference_id``, same content) 200 with ``duplicate: true``,
the same body otherwise; the same ``preference_id`` with other content 409
``preference-conflict``. Writes need a token whenever tokens are configured (as label
writes); every answer comes after the commit.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, json_object, parse_json, read_body
from spectator.service.api.deps import AdminAuth
from spectator.service.api.outcomes import batch_answer, outcome_body
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import PreferenceBatchAnswer, Problem
from spectator.service.labels.feedback_intake import FeedbackService
from spectator.service.labels.feedback_schemas import (
    PreferenceBatchRequest,
    PreferenceInfo,
    PreferenceRequest,
    PreferenceSubmission,
)

__all__ = ["get_feedback", "router"]


async def get_feedback(request: Request) -> FeedbackService:
    service: FeedbackService = request.app.state.feedback
    return service


FeedbackDep = Annotated[FeedbackService, Depends(get_feedback)]

router = APIRouter(tags=["labels"])

_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {
        "model": PreferenceInfo | PreferenceBatchAnswer,
        "description": "A repeat of a stored preference (stored once), or a batch's answers",
    },
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    404: {"model": Problem, "description": "Unknown task, or an episode id not stored"},
    409: {"model": Problem, "description": "preference_id stored with other content"},
    422: {
        "model": Problem,
        "description": "Bad observations, a == b, or an episode of another task",
    },
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


@router.post(
    "/v1/preferences",
    status_code=201,
    response_model=PreferenceInfo,
    summary="Store a pairwise preference between two episodes of a task (a ≻ b, b ≻ a, tie)",
    openapi_extra=body_doc(PreferenceSubmission),
    responses=_ANSWERS,
    dependencies=[AdminAuth],
)
async def submit_preference(request: Request, feedback: FeedbackDep) -> Response:
    raw = await read_body(request)
    members = json_object(raw)
    if members is not None and "preferences" in members:
        batch = parse_json(raw, PreferenceBatchRequest)
        return json_response(batch_answer(await feedback.prefer_batch(batch.preferences)))
    written = await feedback.prefer(parse_json(raw, PreferenceRequest))
    return json_response(outcome_body(written), 201 if written.created else 200)
