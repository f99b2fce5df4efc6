"""``POST /v1/rewards``: stateless scoring of whole trajectories (offline relabelling).

Each trajectory is scored from the learnt initial state by the batched forward of the
torch model; the results equal streaming the same observations through a session (to
float32 rounding; tested). A body over ``SPECTATOR_LARGE_BODY_BYTES``, or a forward of many
steps, runs in the large-request thread (:mod:`spectator.service.offload`): parsing,
observation checks, the forward and serialising, so that the event loop keeps answering
steps meanwhile; only the model lookup stays on the loop. An ensemble's answer adds the
members' std of each reward (``reward_std``) and of each return (``return_std``), from the
same forward (``predict_with_std``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from fastapi import APIRouter, Request
from pydantic import ConfigDict, TypeAdapter, ValidationError
from starlette.responses import Response

from spectator.models import EnsemblePrediction, Prediction
from spectator.service.api.body import body_doc, parse_json, read_body
from spectator.service.api.deps import ResolverDep, SettingsDep
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import Problem, RewardsRequest, RewardsResponse
from spectator.service.offload import in_thread, pace
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.settings import Settings

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["rewards"])

# Below this many steps the forward takes well under a millisecond: run it inline.
_INLINE_STEPS = 4096
#: Bytes of trajectories parsed by one pydantic call in the large-request thread.
_PIECE_BYTES = 64 * 1024
_KEY = re.compile(rb'"trajectories"\s*:\s*\[')
_BOUNDARY = re.compile(rb"\]\s*\]\s*,\s*\[\s*\[")  # between two trajectories
_TRAJECTORIES: TypeAdapter[list[list[list[float]]]] = TypeAdapter(
    list[list[list[float]]], config=ConfigDict(strict=True)
)


def parse_rewards(raw: bytes) -> RewardsRequest:
    """``raw`` as a :class:`RewardsRequest`, as :func:`parse_json` reads it; a large body in
    pieces of about 64 KiB of trajectories (:func:`_in_pieces`), so that its thread lets the
    event loop in between them (one pydantic call over 1 MiB held the GIL for 7 to 15 ms)."""
    if len(raw) > _PIECE_BYTES:
        body = _in_pieces(raw)
        if body is not None:
            return body
    return parse_json(raw, RewardsRequest)


def _in_pieces(raw: bytes) -> RewardsRequest | None:
    """The body parsed as its other members (trajectories: []) and its trajectories a few at
    a time; None (parse it whole) unless that reads it exactly as one call would.

    The trajectories' text runs from the ``[`` after the first ``"trajectories":`` to the
    body's last ``]``, holds no ``"`` and is cut between two trajectories (``]],[[``); the
    text before it has no backslash and closes every string it opens, and the text after
    it has no backslash and no second ``"trajectories"``: then that text is the member's
    value, not part of a string, and the only one. Anything else, every error included, is
    parsed whole, so errors are the ones a single call gives.
    """
    key = _KEY.search(raw)
    if key is None:
        return None
    start, end = key.end() - 1, raw.rfind(b"]") + 1
    prefix, region, suffix = raw[: key.start()], raw[start:end], raw[end:]
    if (
        b"\\" in prefix
        or prefix.count(b'"') % 2
        or b'"trajectories"' in prefix
        or b'"' in region
        or b"\\" in suffix
        or b'"trajectories"' in suffix
    ):
        return None
    try:
        envelope = RewardsRequest.model_validate_json(raw[:start] + b"[]" + suffix)
        trajectories: list[list[list[float]]] = []
        piece = 1  # after the region's "["
        for cut in _BOUNDARY.finditer(region):
            if cut.start() - piece >= _PIECE_BYTES:
                stop = region.index(b"]", cut.start() + 1) + 1  # after the trajectory's "]]"
                trajectories += _TRAJECTORIES.validate_json(b"[" + region[piece:stop] + b"]")
                piece = region.index(b"[", stop)
                pace()
        trajectories += _TRAJECTORIES.validate_json(b"[" + region[piece:])
    except ValidationError:
        return None
    return envelope.model_copy(update={"trajectories": trajectories})


@router.post(
    "/rewards",
    response_model=RewardsResponse,
    summary="Score whole trajectories without a session",
    openapi_extra=body_doc(RewardsRequest),
    responses={
        404: {"model": Problem, "description": "Unknown model"},
        410: {
            "model": Problem,
            "description": "Version retired, or its file now holds other weights (refused)",
        },
        422: {"model": Problem, "description": "Bad observations or too many trajectories"},
    },
)
async def score(request: Request, resolver: ResolverDep, settings: SettingsDep) -> Response:
    raw = await read_body(request)
    large = len(raw) > settings.large_body_bytes
    if large:
        body = await in_thread(parse_rewards, raw)
    else:
        body = parse_json(raw, RewardsRequest)
    served = await resolver.resolve(body.model, body.version)
    count = len(body.trajectories)
    if count > settings.max_trajectories:
        raise ProblemError(
            "too-many-trajectories",
            f"{count} trajectories in one request; the limit is {settings.max_trajectories}: "
            "split them over several requests",
            limit=settings.max_trajectories,
        )
    total = sum(len(t) for t in body.trajectories)
    if total > settings.max_scored_steps:
        raise ProblemError(
            "too-many-steps",
            f"{total} steps in one request; the limit is {settings.max_scored_steps}: split "
            "the trajectories over several requests",
            limit=settings.max_scored_steps,
        )
    if large or total > _INLINE_STEPS:
        return await in_thread(_scored, served, body, settings, in_worker=True)
    return _scored(served, body, settings, in_worker=False)


def _scored(
    served: ServedModel, body: RewardsRequest, settings: Settings, *, in_worker: bool
) -> Response:
    """The checked observations, their forward and the answer (``in_worker``: in the
    large-request thread, which runs torch with ``SPECTATOR_TORCH_THREADS`` threads too)."""
    if in_worker and torch.get_num_threads() != settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)  # OpenMP's count is per thread
    arrays: list[F32] = [
        served.observations(t, f"trajectories[{i}]")
        if t
        else np.zeros((0, served.obs_dim), np.float32)
        for i, t in enumerate(body.trajectories)
    ]
    predictions: Sequence[Prediction | EnsemblePrediction] = served.score(arrays)
    for i, p in enumerate(predictions):
        pace()
        rows: tuple[F32, ...] = (p.rewards, p.hidden)
        returns: tuple[F32, ...] = (p.returns,)
        if isinstance(p, EnsemblePrediction):  # the members' spread must be finite too
            rows, returns = (*rows, p.reward_std), (*returns, p.return_std)
        finite = served.finite_rows(*rows)
        if not finite.all():
            raise served.out_of_range(f"trajectories[{i}][{int(np.argmin(finite))}]")
        if not all(np.isfinite(r) for r in returns):
            raise served.out_of_range(f"trajectories[{i}]")
    content: dict[str, Any] = {
        "model": served.name,
        "version": served.version,
        "rewards": [np.ascontiguousarray(p.rewards) for p in predictions],
        "returns": [np.float32(p.returns) for p in predictions],
        "hidden": [np.ascontiguousarray(p.hidden) for p in predictions],
    }
    if served.ensemble:  # the members' spread; absent for a single model
        spread = [p for p in predictions if isinstance(p, EnsemblePrediction)]
        content["reward_std"] = [np.ascontiguousarray(p.reward_std) for p in spread]
        content["return_std"] = [np.float32(p.return_std) for p in spread]
    return json_response(content, chunked=in_worker)
