"""Labels: ``POST /v1/labels``, ``POST /v1/sessions/{id}/label``, ``GET /v1/labels/stats``
and ``GET /v1/labels/{episode_id}``.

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

from spectator.service.api.body import body_doc, read_json
from spectator.service.api.deps import AdminAuth, ClientAuth
from spectator.service.api.responses import json_response, rfc3339
from spectator.service.api.schemas import Problem
from spectator.service.labels.label_intake import LabelService
from spectator.service.labels.label_schemas import (
    LabelInfo,
    LabelRequest,
    LabelStats,
    SessionLabelRequest,
)
from spectator.service.labels.label_store import StoredLabel

__all__ = ["router"]


async def get_labels(request: Request) -> LabelService:
    service: LabelService = request.app.state.labels
    return service


LabelsDep = Annotated[LabelService, Depends(get_labels)]

router = APIRouter(tags=["labels"])

_WRITE_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {"model": LabelInfo, "description": "A repeat of a stored label: stored once"},
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    404: {"model": Problem, "description": "Unknown model or session"},
    409: {"model": Problem, "description": "episode_id stored with other content"},
    422: {"model": Problem, "description": "Bad observations, length or return"},
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


def _info(label: StoredLabel, duplicate: bool) -> dict[str, Any]:
    return {
        "label_id": label.label_id,
        "episode_id": label.episode_id,
        "model": label.model,
        "version": label.model_version,
        "source": label.source,
        "steps": label.steps,
        "return": label.ret,
        "session_id": label.session_id,
        "created_at": rfc3339(label.created_at),
        "duplicate": duplicate,
    }


def _answer(label: StoredLabel, created: bool) -> Response:
    return json_response(
        _info(label, not created),
        201 if created else 200,
        headers={"Location": f"/v1/labels/{label.episode_id}"},
    )


@router.post(
    "/v1/labels",
    status_code=201,
    response_model=LabelInfo,
    summary="Store a trajectory and its return as a training label",
    openapi_extra=body_doc(LabelRequest),
    responses=_WRITE_ANSWERS,
    dependencies=[AdminAuth],
)
async def submit_label(request: Request, labels: LabelsDep) -> Response:
    body = await read_json(request, LabelRequest)
    return _answer(*await labels.submit(body))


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
    labels: LabelsDep,
    model: Annotated[str | None, Query(max_length=80, description="Only this model.")] = None,
) -> Response:
    return json_response(await labels.stats(model))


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
    return json_response(_info(await labels.get(episode_id), False))
