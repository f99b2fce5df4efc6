"""Tasks: ``POST /v1/tasks``, ``GET /v1/tasks``, ``GET /v1/tasks/{name}`` and
``PUT /v1/tasks/{name}/scale``.

A task is a name and the length of its observations (with optional feature names and a
description); episodes and labels are stored for a task, and a served model ``<task>-<arch>``
belongs to one. The library's tasks are built in; others are created here, once: the same
spec again answers 200, another spec (or a built-in name) 409 ``task-conflict``. Creating
one needs a token whenever tokens are configured; reads follow ``SPECTATOR_AUTH_SCOPE``.

A task's rating scale (``POST /v1/ratings``) is its own resource rather than part of the spec
(the spec of a stored task never changes, and built-in tasks have no stored spec): set once
with ``PUT /v1/tasks/{name}/scale {"scale": [worst, …, best]}``, 201; the same levels again
200; other levels 409 ``scale-conflict``, also once ratings have fixed the default scale
(bad, neutral, good). Setting it needs a token whenever tokens are configured.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Request
from starlette.responses import Response

from spectator.service.api.body import body_doc, read_json
from spectator.service.api.deps import AdminAuth, ClientAuth
from spectator.service.api.outcomes import scale_info
from spectator.service.api.responses import json_response
from spectator.service.api.routes.preferences import FeedbackDep
from spectator.service.api.schemas import Problem
from spectator.service.labels.feedback_schemas import ScaleInfo, ScaleRequest
from spectator.service.labels.task_intake import TaskService
from spectator.service.labels.task_schemas import TaskInfo, TaskList, TaskRequest

__all__ = ["router"]


async def get_tasks(request: Request) -> TaskService:
    service: TaskService = request.app.state.tasks
    return service


TasksDep = Annotated[TaskService, Depends(get_tasks)]

router = APIRouter(prefix="/v1/tasks", tags=["tasks"])

_CREATE_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {"model": TaskInfo, "description": "The same spec exists: stored once"},
    401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
    409: {"model": Problem, "description": "The name has another spec, or is built in"},
    503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
}


@router.post(
    "",
    status_code=201,
    response_model=TaskInfo,
    summary="Define a task: its name and the length of its observations",
    openapi_extra=body_doc(TaskRequest),
    responses=_CREATE_ANSWERS,
    dependencies=[AdminAuth],
)
async def create_task(request: Request, tasks: TasksDep) -> Response:
    body = await read_json(request, TaskRequest)
    info, created = await tasks.create(body)
    return json_response(
        info, 201 if created else 200, headers={"Location": f"/v1/tasks/{body.name}"}
    )


@router.get(
    "",
    response_model=TaskList,
    summary="Every task: built-in ones, then user tasks by name",
    dependencies=[ClientAuth],
)
async def list_tasks(tasks: TasksDep) -> Response:
    return json_response({"tasks": await tasks.all()})


@router.get(
    "/{name}",
    response_model=TaskInfo,
    summary="One task: its spec, stored episodes, labels and served models",
    responses={404: {"model": Problem, "description": "No such task"}},
    dependencies=[ClientAuth],
)
async def get_task(tasks: TasksDep, name: Annotated[str, Path(max_length=64)]) -> Response:
    return json_response(await tasks.info(name))


@router.put(
    "/{name}/scale",
    status_code=201,
    response_model=ScaleInfo,
    summary="Set a task's rating scale, worst level first (once)",
    openapi_extra=body_doc(ScaleRequest),
    responses={
        200: {"model": ScaleInfo, "description": "The same scale is set: stored once"},
        401: {"model": Problem, "description": "Token missing or wrong (tokens are configured)"},
        404: {"model": Problem, "description": "No such task"},
        409: {"model": Problem, "description": "The scale is set to other levels"},
        422: {"model": Problem, "description": "Fewer than 2 levels, or a level twice"},
        503: {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"},
    },
    dependencies=[AdminAuth],
)
async def set_scale(
    request: Request, feedback: FeedbackDep, name: Annotated[str, Path(max_length=64)]
) -> Response:
    body = await read_json(request, ScaleRequest)
    stored, created = await feedback.set_scale(name, body)
    return json_response(scale_info(stored, not created), 201 if created else 200)
