"""The online loops this server shows, for people (the page's loop view at ``/ui#/loops``):
``GET /v1/loops`` and ``GET /v1/loops/{name}``.

The loops are the folders ``spectator serve --loop DIR`` (``SPECTATOR_LOOPS``) names; the
loop's own server names its folder. A listing is each loop's summary (task, kind, labeller,
budget, steps reached and targeted, labels, versions, running or finished); one loop adds
its series: the labelling rounds, the versions with their gate's figures, the retrains,
each episode's true and served return (sampled to at most 2,000 points) and the ``done``
summary. Its files are read as the loop writes them (:mod:`spectator.service.ui.loops`),
in the large-request thread. Reads: they need a token only with
``SPECTATOR_AUTH_SCOPE=all``, as ``GET /v1/tasks/{name}/episodes`` does.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request
from starlette.responses import Response

from spectator.service.api.deps import ClientAuth
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem
from spectator.service.offload import in_thread
from spectator.service.problem import ProblemError
from spectator.service.ui.loop_schemas import LoopList, LoopSeries
from spectator.service.ui.loops import LoopFolders

__all__ = ["router"]


async def get_loops(request: Request) -> LoopFolders:
    loops: LoopFolders = request.app.state.loops
    return loops


LoopsDep = Annotated[LoopFolders, Depends(get_loops)]

router = APIRouter(prefix="/v1/loops", tags=["loops"], dependencies=[ClientAuth])


@router.get(
    "",
    response_model=LoopList,
    summary="The online loops this server shows (spectator serve --loop DIR), each summed up",
)
async def list_loops(loops: LoopsDep) -> Response:
    return json_response({"loops": await in_thread(loops.summaries)})


@router.get(
    "/{name}",
    response_model=LoopSeries,
    summary="One loop's series: labels, versions and their gate, retrains, episodes' returns",
    responses={404: {"model": Problem, "description": "No such loop"}},
)
async def get_loop(loops: LoopsDep, name: Annotated[str, Path(max_length=64)]) -> Response:
    series = await in_thread(loops.series, name)
    if series is None:
        names = await in_thread(loops.names)
        shown = ", ".join(names) if names else "none (spectator serve --loop DIR shows one)"
        raise ProblemError(
            "loop-not-found",
            f"no loop {name!r} is shown by this server: GET /v1/loops lists them; shown: {shown}",
            loop=name,
        )
    return json_response(series)
