"""The per-step routes: ``POST /v1/sessions/{id}/steps`` (one session, one or more
consecutive steps, retry-safe by ``t``) and ``POST /v1/steps`` (one step for each
environment of a vector, errors per item).

They are the hot path: :class:`spectator.service.api.fast_steps.FastSteps` answers them in
front of the app, and the routes here answer what it hands on (and document both). The
answers' content is built by :func:`step_content` and :func:`vector_json`, on either
path. The routes are :class:`spectator.service.api.direct_route.DirectRoute`s: each reads its
own body and checks its own token, and FastAPI's per-request parameter solving is skipped. A
body over ``SPECTATOR_LARGE_BODY_BYTES`` is parsed and its answer serialised in the
large-request thread (:mod:`spectator.service.offload`); the session rules and the store run
on the loop, as for any request (the model work of a many-step request goes to the thread
there).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import orjson
from fastapi import APIRouter, Request
from numpy.typing import NDArray
from starlette.responses import Response

from spectator.service.api.body import body_doc, parse_json, read_body
from spectator.service.api.deps import check_client_token, state_of
from spectator.service.api.direct_route import DirectRoute
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import (
    EnsembleStepResponse,
    Problem,
    StepRequest,
    StepResponse,
    VectorStepRequest,
    VectorStepResponse,
)
from spectator.service.metrics import Metrics
from spectator.service.offload import in_thread, pace
from spectator.service.problem import ProblemError
from spectator.service.session_record import StepAnswer
from spectator.service.vector_step import SteppedRows, VectorAnswer

__all__ = ["router", "step_content", "vector_json"]

router = APIRouter(prefix="/v1", tags=["sessions"], route_class=DirectRoute)


@router.post(
    "/sessions/{session_id}/steps",
    response_model=StepResponse | EnsembleStepResponse,
    summary="Reward one or more consecutive steps starting at index t",
    description=(
        "Advances the session by the observations sent, if `t` is its next index. A repeat "
        "of the last request (same `t`, same observations) returns the same answer without "
        "advancing; any other `t` is a 409 whose `expected_t` is the next index. A session "
        "on an ensemble also gets `reward_std`, the members' std of each reward."
    ),
    openapi_extra=body_doc(StepRequest),
    responses={
        404: {"model": Problem, "description": "Unknown session"},
        409: {"model": Problem, "description": "Step index out of order"},
        410: {"model": Problem, "description": "Session expired: replay the episode"},
        422: {"model": Problem, "description": "Wrong length, NaN/inf, too many steps"},
    },
)
async def step_session(session_id: str, request: Request) -> Response:
    state = state_of(request)
    check_client_token(request, state.settings)
    raw = await read_body(request)
    large = len(raw) > state.settings.large_body_bytes
    body = await in_thread(parse_json, raw, StepRequest) if large else parse_json(raw, StepRequest)
    answer = await state.sessions.step(session_id, body.t, body.observations)
    content = step_content(answer)
    headers = {"X-Spectator-Replayed": "1"} if answer.replayed else None
    if large:
        return await in_thread(json_response, content, headers=headers, chunked=True)
    return json_response(content, headers=headers)


@router.post(
    "/steps",
    response_model=VectorStepResponse,
    summary="Step many sessions at once (a vector of environments)",
    description=(
        "Each item steps one session by one observation, with the same rules as "
        "`POST /v1/sessions/{id}/steps`. Items fail alone: a failed item carries a problem "
        "object in `error` and the others are answered. The response lists the items in "
        "request order."
    ),
    openapi_extra=body_doc(VectorStepRequest),
    responses={422: {"model": Problem, "description": "Too many items, or a bad schema"}},
)
async def step_vector(request: Request) -> Response:
    state = state_of(request)
    check_client_token(request, state.settings)
    raw = await read_body(request)
    large = len(raw) > state.settings.large_body_bytes
    if large:
        body = await in_thread(parse_json, raw, VectorStepRequest)
    else:
        body = parse_json(raw, VectorStepRequest)
    ids = [item.session_id for item in body.items]
    answer = await state.sessions.step_vector(
        ids, [item.t for item in body.items], [item.observation for item in body.items]
    )
    if large:
        return await in_thread(_vector_answer, state.metrics, ids, answer)
    return _vector_answer(state.metrics, ids, answer)


def step_content(answer: StepAnswer) -> dict[str, Any]:
    """The JSON object a steps request answers."""
    content: dict[str, Any] = {
        "rewards": answer.rewards,
        "hidden": answer.hidden,
        "cell": answer.cell,
        "t": answer.t,
    }
    if answer.reward_std is not None:  # an ensemble's session; absent for a single model
        content["reward_std"] = answer.reward_std
    return content


#: One stepped item's answer; the reward, the rows of hidden and cell, and the std are
#: orjson's own text of float32 values, cut out of the whole arrays' (what it writes for each
#: value does not depend on where the value sits).
_ROW = '{"session_id":"%s","reward":%s,"hidden":[%s],"cell":[%s],"t":%d}'
_ROW_STD = '{"session_id":"%s","reward":%s,"hidden":[%s],"cell":[%s],"t":%d,"reward_std":%s}'
#: Items written by one % call.
_ROWS_PER_CALL = 256


def _values(array: NDArray[np.float32]) -> list[str]:
    """orjson's text of each value of ``array`` (n,), or of each row of it (n, m) without
    the brackets."""
    text = orjson.dumps(np.ascontiguousarray(array), option=orjson.OPT_SERIALIZE_NUMPY).decode()
    if array.ndim == 1:
        return text[1:-1].split(",") if len(array) else []
    return text[2:-2].split("],[") if len(array) else []


class _RowsText:
    """The text of a vector step's rows, written once: each row's reward, hidden, cell and
    std (an ensemble's) as orjson writes them."""

    def __init__(self, rows: SteppedRows) -> None:
        self.t = rows.t
        self.rewards, self.hidden = _values(rows.rewards), _values(rows.hidden)
        self.cell = _values(rows.cell)
        self.std = None if rows.reward_std is None else _values(rows.reward_std)

    def items(self, session_ids: Sequence[str], which: list[int]) -> list[str]:
        """The answers of items ``which`` (positions in the request, and rows), each as
        orjson writes ``step_content``'s dict of the item's StepAnswer, joined by commas in
        chunks; an item's session id is one ``check_id`` took (no character JSON escapes)."""
        std = self.std
        width = 5 if std is None else 6
        out = []
        for start in range(0, len(which), _ROWS_PER_CALL):
            pace()
            chunk = which[start : start + _ROWS_PER_CALL]
            args: list[Any] = [None] * (width * len(chunk))
            args[0::width] = [session_ids[k] for k in chunk]
            args[1::width] = [self.rewards[k] for k in chunk]
            args[2::width] = [self.hidden[k] for k in chunk]
            args[3::width] = [self.cell[k] for k in chunk]
            args[4::width] = [self.t[k] for k in chunk]
            if std is not None:
                args[5::width] = [std[k] for k in chunk]
            template = ",".join([_ROW if std is None else _ROW_STD] * len(chunk))
            out.append(template % tuple(args))
        return out


def vector_json(metrics: Metrics, session_ids: Sequence[str], answer: VectorAnswer) -> bytes:
    """The JSON a vector step answers: the bytes orjson writes for ``{"items": [...],
    "errors": n}`` with an answer or a problem per item, in order, each answer as
    :func:`step_content` would have it for a one-step StepAnswer (each problem counted in
    ``spectator_errors_total``)."""
    text = None if answer.rows is None else _RowsText(answer.rows)
    parts: list[str] = []
    errors = 0
    run: list[int] = []  # consecutive items answered by their rows: written together
    for k, (session_id, result) in enumerate(zip(session_ids, answer.results, strict=True)):
        if result is None:
            run.append(k)
            continue
        if run:
            assert text is not None
            parts += text.items(session_ids, run)
            run = []
        if not k & 15:
            pace()  # every 16 items: well within offload.PACE_S of work
        if isinstance(result, ProblemError):
            errors += 1
            metrics.child(metrics.errors, result.slug).inc()
            item: dict[str, Any] = {"session_id": session_id, "error": result.body()}
        else:
            item = {
                "session_id": session_id,
                "reward": result.rewards[0],
                "hidden": result.hidden[0],
                "cell": result.cell,
                "t": result.t,
            }
            if result.reward_std is not None:  # an ensemble's session
                item["reward_std"] = result.reward_std[0]
        parts.append(orjson.dumps(item, option=orjson.OPT_SERIALIZE_NUMPY).decode())
    if run:
        assert text is not None
        parts += text.items(session_ids, run)
    return ('{"items":[' + ",".join(parts) + f'],"errors":{errors}}}').encode()


def _vector_answer(metrics: Metrics, session_ids: Sequence[str], answer: VectorAnswer) -> Response:
    return Response(vector_json(metrics, session_ids, answer), media_type="application/json")
