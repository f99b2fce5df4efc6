"""The per-step routes: ``POST /v1/sessions/{id}/steps`` (one session, one or more
consecutive steps, retry-safe by ``t``) and ``POST /v1/steps`` (one step for each
environment of a vector, errors per item).

They are the hot path: :class:`spectator.service.api.fast_steps.FastSteps` answers them in
front of the app, and the routes here answer what it hands on (and document both). The
answers' content is built by :func:`step_content` and :func:`vector_content`, on either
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

from fastapi import APIRouter, Request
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

__all__ = ["router", "step_content", "vector_content"]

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
    results = await state.sessions.step_vector(
        [(item.session_id, item.t, item.observation) for item in body.items]
    )
    ids = [item.session_id for item in body.items]
    if large:
        return await in_thread(_vector_answer, state.metrics, ids, results)
    return _vector_answer(state.metrics, ids, results)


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


def vector_content(
    metrics: Metrics, session_ids: Sequence[str], results: Sequence[StepAnswer | ProblemError]
) -> dict[str, Any]:
    """The JSON object a vector step answers: an answer or a problem per item, in order
    (each problem counted in ``spectator_errors_total``)."""
    out: list[dict[str, Any]] = []
    errors = 0
    for k, (session_id, result) in enumerate(zip(session_ids, results, strict=True)):
        if not k & 15:
            pace()  # every 16 items: well within offload.PACE_S of work
        if isinstance(result, ProblemError):
            errors += 1
            metrics.child(metrics.errors, result.slug).inc()
            out.append({"session_id": session_id, "error": result.body()})
        else:
            answer = {
                "session_id": session_id,
                "reward": result.rewards[0],
                "hidden": result.hidden[0],
                "cell": result.cell,
                "t": result.t,
            }
            if result.reward_std is not None:  # an ensemble's session
                answer["reward_std"] = result.reward_std[0]
            out.append(answer)
    return {"items": out, "errors": errors}


def _vector_answer(
    metrics: Metrics, session_ids: Sequence[str], results: Sequence[StepAnswer | ProblemError]
) -> Response:
    return json_response(vector_content(metrics, session_ids, results))
