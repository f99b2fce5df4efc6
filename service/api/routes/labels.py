"""Labels: ``POST /v1/labels``, ``POST /v1/sessions/{id}/label``, ``GET /v1/labels/stats``
and ``GET /v1/labels/{episode_id}``.

``POST /v1/labels`` takes a label in one of three forms, told apart by their members: the
model form ``{model, observations, return}`` (a trajectory checked against a served model),
the task form ``{task, observations, return}`` (an episode of a task stored with its return,
in one transaction) and the episode form ``{episode_id, return}`` (a return for an episode
stored earlier, e.g. a recorded session that has ended); or a batch ``{"labels": […]}`` of
any of them, answered per item.

Writes need a bearer token whenever tokens are configured (like the admin calls: a label
changes what the next model learns); reads follow ``SPECTATOR_AUTH_SCOPE``. A label newly
stored answers 201; a repeat of a stored label (same ``episode_id``, same content) answers
200 with ``duplicate: true`` and stores nothing; the same ``episode_id`` with other content
is a 409 ``label-conflict``. Every answer comes after the row is committed to disk.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request
from starlette.responses import Response

from spectator.labelstore import model_task
from spectator.service.api.body import body_doc, json_object, parse_json, read_body, read_json
from spectator.service.api.deps import AdminAuth, ClientAuth
from spectator.service.api.outcomes import batch_answer, label_info, location, outcome_body
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import LabelBatchAnswer, Problem
from spectator.service.labels.episode_intake import EpisodeService, label_form
from spectator.service.labels.label_intake import LabelService
from spectator.service.labels.label_schemas import (
    LabelBatchRequest,
    LabelInfo,
    LabelRequest,
    LabelStats,
    LabelSubmission,
    SessionLabelRequest,
    TaskLabelInfo,
)
from spectator.service.labels.label_store import StoredLabel
from spectator.service.labels.task_intake import TaskService

__all__ = ["router"]


async def get_labels(request: Request) -> LabelService:
    service: LabelService = request.app.state.labels
    return service


async def get_episodes(request: Request) -> EpisodeService:
    service: EpisodeService = request.app.state.episodes
    return service


LabelsDep = Annotated[LabelService, Depends(get_labels)]
EpisodesDep = Annotated[EpisodeService, Depends(get_episodes)]

router = APIRouter(tags=["labels"])

_WRITE_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {"model": LabelInfo, "description": "A repeat of a stored label: stored once"},
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    404: {"model": Problem, "description": "Unknown model or session"},
    409: {"model": Problem, "description": "episode_id stored with other content"},
    422: {"model": Problem, "description": "Bad observations, length or return"},
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


def _answer(label: StoredLabel, created: bool) -> Response:
    return json_response(
        label_info(label, not created),
        201 if created else 200,
        headers={"Location": f"/v1/labels/{label.episode_id}"},
    )


@router.post(
    "/v1/labels",
    status_code=201,
    response_model=LabelInfo | TaskLabelInfo,
    summary="Store a trajectory's return as a training label (model, task or episode form)",
    openapi_extra=body_doc(LabelSubmission),
    responses={
        **_WRITE_ANSWERS,
        200: {
            "model": LabelInfo | TaskLabelInfo | LabelBatchAnswer,
            "description": "A repeat of a stored label (stored once), or a batch's answers",
        },
        404: {"model": Problem, "description": "Unknown model, task or episode"},
    },
    dependencies=[AdminAuth],
)
async def submit_label(request: Request, labels: LabelsDep, episodes: EpisodesDep) -> Response:
    raw = await read_body(request)
    members = json_object(raw)
    form = label_form(members) if members is not None else LabelRequest
    if members is not None and "labels" in members:
        batch = parse_json(raw, LabelBatchRequest)
        return json_response(batch_answer(await episodes.label_batch(batch.labels)))
    body = parse_json(raw, form)
    if isinstance(body, LabelRequest):
        return _answer(*await labels.submit(body))
    written = await episodes.label(body)
    return json_response(
        outcome_body(written), 201 if written.created else 200, headers=location(written)
    )


@router.post(
    "/v1/sessions/{session_id}/label",
    status_code=201,
    response_model=LabelInfo,
    summary="Label a recorded session (created with record: true) with its return",
    openapi_extra=body_doc(SessionLabelRequest),
    responses={
        **_WRITE_ANSWERS,
        409: {"model": Problem, "description": "Not recorded, or episode_id taken"},
        410: {"model": Problem, "description": "Session expired"},
    },
    dependencies=[AdminAuth],
)
async def label_session(session_id: str, request: Request, labels: LabelsDep) -> Response:
    body = await read_json(request, SessionLabelRequest)
    return _answer(*await labels.submit_session(session_id, body))


@router.get(
    "/v1/labels/stats",
    response_model=LabelStats,
    summary="Stored labels per model and per source",
    dependencies=[ClientAuth],
)
async def label_stats(
    request: Request,
    labels: LabelsDep,
    model: Annotated[str | None, Query(max_length=80, description="Only this model.")] = None,
) -> Response:
    answer = await labels.stats(model)
    tasks: TaskService = request.app.state.tasks
    answer["tasks"] = await tasks.counts(None if model is None else model_task(model))
    return json_response(answer)


@router.get(
    "/v1/labels/{episode_id}",
    response_model=LabelInfo,
    summary="One stored label (without its observations)",
    responses={404: {"model": Problem, "description": "No such label"}},
    dependencies=[ClientAuth],
)
async def get_label(
    labels: LabelsDep, episode_id: Annotated[str, Path(max_length=128)]
) -> Response:
    return json_response(label_info(await labels.get(episode_id), False))
