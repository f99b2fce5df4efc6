"""Active queries: ``GET /v1/queries``, the stored episodes (or pairs of them) of a task most
worth labelling next (:mod:`spectator.service.labels.queries`).

``task`` (required), ``kind`` (``return``, ``preference`` or ``rating``; default ``return``),
``n`` (1 to 100; default 10), ``strategy`` (``disagreement``, the default, ``hedged``: half
by disagreement and half drawn, or ``random``),
``model`` (an ensemble of the task, ``name`` or ``name@version``; default: the task's served
ensemble, CSC first) and ``seed``. A read: it needs a token only with
``SPECTATOR_AUTH_SCOPE=all``, as ``GET /v1/tasks`` does.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request
from starlette.responses import Response

from spectator.service.api.deps import ClientAuth
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem
from spectator.service.labels.queries import QueryService
from spectator.service.labels.query_schemas import QueryAnswer, QueryKind, QueryStrategy

__all__ = ["router"]

#: The most proposals one query answers.
MAX_PROPOSALS = 100


async def get_queries(request: Request) -> QueryService:
    service: QueryService = request.app.state.queries
    return service


QueriesDep = Annotated[QueryService, Depends(get_queries)]

router = APIRouter(tags=["labels"])

_ANSWERS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "Token missing or wrong (SPECTATOR_AUTH_SCOPE=all)"},
    404: {"model": Problem, "description": "Unknown task, or unknown model"},
    409: {
        "model": Problem,
        "description": "strategy=disagreement or hedged, and no ensemble of the task",
    },
    410: {"model": Problem, "description": "The model version asked for is no longer served"},
    422: {
        "model": Problem,
        "description": "A bad kind, strategy, n or seed, or a model that is not an ensemble "
        "of the task",
    },
    503: {
        "model": Problem,
        "description": "Models still loading, or the label store unavailable (Retry-After)",
    },
}


@router.get(
    "/v1/queries",
    response_model=QueryAnswer,
    summary="The stored unlabelled episodes (or pairs) of a task most worth labelling next",
    responses=_ANSWERS,
    dependencies=[ClientAuth],
)
async def propose(
    queries: QueriesDep,
    task: Annotated[str, Query(max_length=64, description="The task.")],
    kind: Annotated[QueryKind, Query(description="The kind of label to ask for.")] = "return",
    n: Annotated[int, Query(ge=1, le=MAX_PROPOSALS, description="How many proposals.")] = 10,
    strategy: Annotated[
        QueryStrategy,
        Query(
            description="Score by an ensemble's disagreement; hedged: half so, half drawn "
            "uniformly; random: draw uniformly, no model."
        ),
    ] = "disagreement",
    model: Annotated[
        str | None,
        Query(max_length=200, description="The ensemble (default: the task's, CSC first)."),
    ] = None,
    seed: Annotated[int | None, Query(ge=0, le=2**63 - 1, description="Seed of the draws.")] = None,
) -> Response:
    return json_response(await queries.propose(task, kind, n, strategy, model, seed))
