"""Reading stored episodes and a task's map back, for people (the page at ``/ui``):
``GET /v1/tasks/{name}/episodes``, ``GET /v1/episodes/{episode_id}`` and
``GET /v1/tasks/{name}/layout``.

A listing is one page of a task's stored episodes, newest first, each with what is stored
about it (its return, its rating, how many preferences compare it); one episode adds its
observations (T × D) and, for a built-in task, the oracle's reward and hidden state per
step. The layout is the map a 2D navigation task's positions are drawn on (its zones, from
the task package: :mod:`spectator.service.ui.layout`); ``null`` for other tasks. Reads:
they need a token only with ``SPECTATOR_AUTH_SCOPE=all``, as ``GET /v1/tasks`` does.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Path, Query, Request
from starlette.responses import Response

from spectator.labelstore import DEFAULT_SCALE
from spectator.service.api.deps import ClientAuth
from spectator.service.api.responses import json_response, rfc3339
from spectator.service.api.routes.tasks import TasksDep
from spectator.service.api.schemas import Problem
from spectator.service.labels.episode_reads import EpisodeLabels, EpisodeReads, ListedEpisode
from spectator.service.labels.label_schemas import EPISODE_ID_PATTERN
from spectator.service.labels.store_call import in_thread
from spectator.service.labels.task_intake import TaskService
from spectator.service.problem import ProblemError
from spectator.service.ui.layout import task_layout
from spectator.tasks import TASKS
from spectator.tasks.registry import make_oracle

__all__ = ["MAX_PAGE", "router"]

#: The most episodes one listing answers.
MAX_PAGE = 500


async def get_reads(request: Request) -> EpisodeReads:
    reads: EpisodeReads = request.app.state.episode_reads
    return reads


ReadsDep = Annotated[EpisodeReads, Depends(get_reads)]

router = APIRouter(tags=["episodes"], dependencies=[ClientAuth])

_UNAVAILABLE = {"model": Problem, "description": "Label store unavailable: retry (Retry-After)"}


async def _scale(tasks: TaskService, task: str) -> tuple[str, ...]:
    stored = await in_thread(tasks.feedback.scale, task)
    return stored.scale if stored is not None else DEFAULT_SCALE


def _labels(labels: EpisodeLabels, scale: tuple[str, ...]) -> dict[str, Any]:
    rating = None
    if labels.rating is not None:
        index, source = labels.rating
        level = scale[index] if index < len(scale) else None
        rating = {"rating": level, "index": index, "source": source}
    return {
        "return": None if labels.ret is None else {"value": labels.ret[0], "source": labels.ret[1]},
        "rating": rating,
        "preferences": labels.preferences,
    }


def _listed(item: ListedEpisode, scale: tuple[str, ...]) -> dict[str, Any]:
    e = item.episode
    return {
        "episode_id": e.episode_id,
        "task": e.task,
        "source": e.source,
        "steps": e.steps,
        "obs_dim": e.obs_dim,
        "session_id": e.session_id,
        "created_at": rfc3339(e.created_at),
        "labels": _labels(item.labels, scale),
    }


@router.get(
    "/v1/tasks/{name}/episodes",
    summary="A page of a task's stored episodes, newest first, with their labels",
    responses={404: {"model": Problem, "description": "No such task"}, 503: _UNAVAILABLE},
)
async def list_episodes(
    tasks: TasksDep,
    reads: ReadsDep,
    name: Annotated[str, Path(max_length=64)],
    offset: Annotated[int, Query(ge=0, le=2**31, description="Episodes to skip.")] = 0,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="Most episodes.")] = 100,
    unlabelled: Annotated[
        bool, Query(description="Only episodes without a return, rating or preference.")
    ] = False,
) -> Response:
    spec = await tasks.spec(name)
    page = await in_thread(reads.page, spec.name, offset, limit, unlabelled)
    scale = await _scale(tasks, spec.name)
    return json_response(
        {
            "task": spec.name,
            "total": page.total,
            "offset": offset,
            "scale": list(scale),
            "items": [_listed(item, scale) for item in page.items],
        }
    )


def _oracle(task: str, observations: np.ndarray) -> dict[str, Any] | None:
    """The built-in task's oracle along the episode, or None (a user task, or observations
    the oracle cannot read)."""
    if task not in TASKS:
        return None
    try:
        oracle = make_oracle(task)
        trace = oracle.run(observations)
    except ValueError:
        return None
    return {
        "rewards": trace.rewards.astype(np.float32),
        "hidden": trace.hidden.astype(np.float32),
        "hidden_names": list(getattr(oracle, "hidden_names", ())),
    }


@router.get(
    "/v1/episodes/{episode_id}",
    summary="One stored episode: its observations and labels (and a built-in task's oracle)",
    responses={404: {"model": Problem, "description": "No such episode"}, 503: _UNAVAILABLE},
)
async def get_episode(
    tasks: TasksDep,
    reads: ReadsDep,
    episode_id: Annotated[str, Path(pattern=EPISODE_ID_PATTERN)],
) -> Response:
    found = await in_thread(reads.one, episode_id)
    if found is None:
        raise ProblemError(
            "episode-not-found",
            f"no stored episode {episode_id!r}: GET /v1/tasks/{{name}}/episodes lists a "
            "task's episodes",
            episode_id=episode_id,
        )
    item, observations = found
    scale = await _scale(tasks, item.episode.task)
    spec = await tasks.find(item.episode.task)
    names = list(spec.obs_names) if spec is not None and spec.obs_names is not None else None
    return json_response(
        {
            **_listed(item, scale),
            "obs_names": names,
            "observations": observations,
            "oracle": _oracle(item.episode.task, observations),
        }
    )


@router.get(
    "/v1/tasks/{name}/layout",
    summary="The map a 2D navigation task's positions are drawn on (null for other tasks)",
    responses={404: {"model": Problem, "description": "No such task"}},
)
async def get_layout(tasks: TasksDep, name: Annotated[str, Path(max_length=64)]) -> Response:
    spec = await tasks.spec(name)
    return json_response({"task": spec.name, "layout": task_layout(spec.name)})
