"""Sessions: ``POST /v1/sessions``, ``GET`` and ``DELETE /v1/sessions/{id}``; stepping is in
:mod:`spectator.service.api.routes.steps`."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, read_json
from spectator.service.api.deps import SessionsDep
from spectator.service.api.responses import json_response, rfc3339
from spectator.service.api.schemas import (
    CreateSession,
    Problem,
    SessionCreated,
    SessionInfo,
    SessionSummary,
)
from spectator.service.session_record import SessionRecord

__all__ = ["router"]

router = APIRouter(prefix="/v1/sessions", tags=["sessions"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Problem, "description": "Unknown session"},
    410: {"model": Problem, "description": "Session expired: replay the episode"},
}


def _summary(rec: SessionRecord) -> dict[str, Any]:
    return {
        "session_id": rec.session_id,
        "model": rec.model,
        "version": rec.version,
        "steps": rec.t,
        "return": rec.total,
        "hidden": np.ascontiguousarray(rec.hidden()),
        "cell": np.ascontiguousarray(rec.cell()),
    }


@router.post(
    "",
    status_code=201,
    response_model=SessionCreated,
    summary="Start an episode on a model (the latest version unless pinned)",
    openapi_extra=body_doc(CreateSession),
    responses={
        404: {"model": Problem, "description": "Unknown model or version"},
        410: {
            "model": Problem,
            "description": "Version retired, or its file now holds other weights (refused)",
        },
        429: {"model": Problem, "description": "Session limit reached (see Retry-After)"},
    },
)
async def create_session(request: Request, sessions: SessionsDep) -> Response:
    body = await read_json(request, CreateSession)
    rec = await sessions.create(body.model, body.version, body.record)
    content = {
        "session_id": rec.session_id,
        "model": rec.model,
        "version": rec.version,
        "hidden": np.ascontiguousarray(rec.hidden()),
        "cell": np.ascontiguousarray(rec.cell()),
        "t": rec.t,
        "expires_at": rfc3339(rec.expires_at),
        "record": rec.record,
    }
    return json_response(content, 201, headers={"Location": f"/v1/sessions/{rec.session_id}"})


@router.get(
    "/{session_id}",
    response_model=SessionInfo,
    summary="A session's state: next index, hidden state, expiry",
    responses=_ERRORS,
)
async def get_session(session_id: str, sessions: SessionsDep) -> Response:
    rec = await sessions.get(session_id)
    content = _summary(rec) | {
        "t": rec.t,
        "created_at": rfc3339(rec.created_at),
        "expires_at": rfc3339(rec.expires_at),
        "record": rec.record,
    }
    return json_response(content)


@router.delete(
    "/{session_id}",
    response_model=SessionSummary,
    summary="End an episode: its step count and predicted return",
    responses=_ERRORS,
)
async def close_session(session_id: str, sessions: SessionsDep) -> Response:
    return json_response(_summary(await sessions.close(session_id)))
