"""Responses serialised with orjson: :func:`json_response` and :func:`problem_response`.

Endpoints return these directly, so FastAPI does no response validation on the hot path
(the declared response models still document ``/docs``). orjson writes numpy float32 arrays
as their shortest round-trip decimals, so a reward read back into float32 is bit-identical
to the one the model computed.

:func:`json_bytes` writes the same bytes as ``orjson.dumps`` in short calls: a large
request's thread serialises its answer with it (:mod:`spectator.service.offload`), so that
it can hand the GIL back to the event loop between chunks of rows.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
import orjson
from starlette.responses import Response

from spectator.service.offload import CHUNK_ROWS, pace
from spectator.service.problem import PROBLEM_MEDIA_TYPE, ProblemError

__all__ = ["json_bytes", "json_response", "problem_response", "rfc3339"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def json_bytes(content: Any) -> bytes:
    """``orjson.dumps(content)``, byte for byte, in calls of about :data:`CHUNK_ROWS` rows
    each (a list's items and the rows of the arrays in them count), with the event loop's
    turn between them in the large-request thread (:func:`~spectator.service.offload.pace`)."""
    pace()
    if isinstance(content, dict):
        parts = [orjson.dumps(k) + b":" + json_bytes(v) for k, v in content.items()]
        return b"{" + b",".join(parts) + b"}"
    if isinstance(content, np.ndarray) and content.ndim >= 1 and len(content) > CHUNK_ROWS:
        return b"[" + b",".join(_items(content, CHUNK_ROWS)) + b"]"
    if isinstance(content, list | tuple) and len(content) > 1:
        return b"[" + b",".join(_batches(content)) + b"]"
    return orjson.dumps(content, option=_OPTIONS)


def _rows(value: Any) -> int:
    return len(value) if isinstance(value, np.ndarray) and value.ndim >= 1 else 1


def _items(content: Any, step: int) -> list[bytes]:
    """The items of ``content`` written ``step`` at a time, without their brackets."""
    parts = []
    for i in range(0, len(content), step):
        pace()
        parts.append(orjson.dumps(content[i : i + step], option=_OPTIONS)[1:-1])
    return parts


def _batches(content: list[Any] | tuple[Any, ...]) -> list[bytes]:
    """A list's items written a batch of about :data:`CHUNK_ROWS` rows at a time."""
    parts: list[bytes] = []
    start = rows = 0
    for i, value in enumerate(content):
        pace()
        size = _rows(value)
        if size > CHUNK_ROWS:
            if i > start:
                parts.append(orjson.dumps(list(content[start:i]), option=_OPTIONS)[1:-1])
            parts.append(json_bytes(value))
            start, rows = i + 1, 0
            continue
        if rows + size > CHUNK_ROWS and i > start:
            parts.append(orjson.dumps(list(content[start:i]), option=_OPTIONS)[1:-1])
            start, rows = i, 0
        rows += size
    if len(content) > start:
        parts.append(orjson.dumps(list(content[start:]), option=_OPTIONS)[1:-1])
    return parts


def json_response(
    content: Any,
    status_code: int = 200,
    headers: dict[str, str] | None = None,
    *,
    chunked: bool = False,
) -> Response:
    """``content`` as JSON; ``chunked`` (in a large request's thread) with :func:`json_bytes`."""
    return Response(
        json_bytes(content) if chunked else orjson.dumps(content, option=_OPTIONS),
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
