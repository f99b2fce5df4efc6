"""Responses serialised with orjson: :func:`json_response` and :func:`problem_response`.

Endpoints return these directly, so FastAPI does no response validation on the hot path
(the declared response models still document ``/docs``). orjson writes numpy float32 arrays
as their shortest round-trip decimals, so a reward read back into float32 is bit-identical
to the one the model computed.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import orjson
from starlette.responses import Response

from spectator.service.problem import PROBLEM_MEDIA_TYPE, ProblemError

__all__ = ["json_response", "problem_response", "rfc3339"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def json_response(
    content: Any, status_code: int = 200, headers: dict[str, str] | None = None
) -> Response:
    return Response(
        orjson.dumps(content, option=_OPTIONS),
        status_code=status_code,
        headers=headers,
        media_type="application/json",
    )


def problem_response(problem: ProblemError, instance: str | None = None) -> Response:
    return Response(
        orjson.dumps(problem.body(instance), option=_OPTIONS),
        status_code=problem.status,
        headers=problem.headers or None,
        media_type=PROBLEM_MEDIA_TYPE,
    )


def rfc3339(timestamp: float) -> str:
    """Unix time → ``2024-05-01T12:00:00.123Z``."""
    return datetime.fromtimestamp(timestamp, UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
