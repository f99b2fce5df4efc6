"""What each API call sends and how its answer is read, once for both clients (sans-IO).

Every call of :class:`spectator.client.RewardClient` and
:class:`spectator.client.AsyncRewardClient` is written here as a *plan*: a generator that
yields the requests it needs, ``(method, path, body)``, is sent each decoded JSON answer (or
has the client's :mod:`spectator.client.errors` exception thrown in at its ``yield``) and
returns the call's result. The synchronous client runs a plan with blocking requests
(:func:`run`), the asyncio one with awaited requests (:func:`arun`), so request bodies, answer
parsing and the recovery of a lost session (a new session on the same version, then the
episode replayed in chunks) exist once and the two cannot drift.

Example:
    >>> answers = {"/v1/models": {"models": [], "directory": "/m"}}
    >>> run(models(), lambda method, path, body: answers[path])
    []
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Awaitable, Callable, Generator, Sequence
from typing import Any, TypeVar
from urllib.parse import quote

import numpy as np
from numpy.typing import ArrayLike

from spectator.client.errors import SESSION_LOST, APIError, SpectatorError, error_from_problem
from spectator.client.session_state import SessionState
from spectator.client.wire import (
    F32,
    ModelInfo,
    ModelVersion,
    ScoredTrajectories,
    StepResult,
    VectorStepResult,
    as_observations,
    as_rows,
    as_trajectory,
    parse_cell,
    parse_model_version,
    parse_scored,
)

__all__ = [
    "REPLAY_CHUNK",
    "Plan",
    "arun",
    "close_session",
    "create_session",
    "label",
    "label_session",
    "label_stats",
    "model",
    "model_path",
    "models",
    "ready",
    "replay",
    "rewards",
    "run",
    "split_ref",
    "step",
    "vector_body",
    "vector_steps",
]

log = logging.getLogger(__name__)

T = TypeVar("T")
#: A request a plan needs: ``(method, path, JSON body or None)``.
Request = tuple[str, str, Any]
Plan = Generator[Request, Any, T]

#: Observations per steps call when replaying an episode (the server's default limit).
REPLAY_CHUNK = 1024


def run(plan: Plan[T], request: Callable[[str, str, Any], Any]) -> T:
    """Runs ``plan`` with a blocking ``request(method, path, body)``; returns its result."""
    try:
        call = next(plan)
        while True:
            try:
                answer = request(*call)
            except SpectatorError as exc:
                call = plan.throw(exc)
            else:
                call = plan.send(answer)
    except StopIteration as done:
        result: T = done.value
        return result


async def arun(plan: Plan[T], request: Callable[[str, str, Any], Awaitable[Any]]) -> T:
    """:func:`run` with an awaited ``request``."""
    try:
        call = next(plan)
        while True:
            try:
                answer = await request(*call)
            except SpectatorError as exc:
                call = plan.throw(exc)
            else:
                call = plan.send(answer)
    except StopIteration as done:
        result: T = done.value
        return result


def model_path(name: str, version: int | None) -> str:
    """``GET /v1/models/{name}`` or ``…/{name}@{version}``."""
    return "/v1/models/" + quote(name, safe="") + (f"@{version}" if version is not None else "")


def split_ref(model: str, version: int | None = None) -> tuple[str, int | None]:
    """``"key-csc@2"`` → ``("key-csc", 2)``; an explicit ``version`` wins."""
    name, _, pinned = model.partition("@")
    if version is None and pinned:
        if not pinned.isdigit():
            raise ValueError(f"{model!r}: the version after '@' must be a positive integer")
        version = int(pinned)
    return name, version


# -- models --------------------------------------------------------------------------------
def ready() -> Plan[bool]:
    """Whether the server has loaded its models (``GET /readyz`` answers 200)."""
    try:
        yield ("GET", "/readyz", None)
    except SpectatorError:
        return False
    return True


def models() -> Plan[list[ModelInfo]]:
    """Every served model (``GET /v1/models``)."""
    data = yield ("GET", "/v1/models", None)
    return [ModelInfo.from_json(m) for m in data["models"]]


def model(ref: str, version: int | None = None) -> Plan[ModelVersion]:
    """One model version's details: the latest, unless ``key-csc@2`` or ``version`` pins one."""
    name, version = split_ref(ref, version)
    return parse_model_version((yield ("GET", model_path(name, version), None)), version)


# -- sessions ------------------------------------------------------------------------------
def create_session(
    ref: str, version: int | None = None, record: bool = False
) -> Plan[dict[str, Any]]:
    """``POST /v1/sessions``: the server's answer as it is."""
    name, version = split_ref(ref, version)
    body: dict[str, Any] = {"model": name, "record": record}
    if version is not None:
        body["version"] = version
    created: dict[str, Any] = yield ("POST", "/v1/sessions", body)
    return created


def step(state: SessionState, x: F32) -> Plan[StepResult]:
    """One steps call of a session (x (n, D)), recovering a lost session by :func:`replay`."""
    try:
        data = yield ("POST", state.path + "/steps", state.step_body(x))
    except SESSION_LOST as exc:
        if not state.can_recover():
            raise
        return (yield from replay(state, x, exc))
    return state.advance(x, data)


def replay(state: SessionState, x: F32, cause: APIError) -> Plan[StepResult]:
    """Replays the episode and x (n, D) into a new session on the same model version (three
    tries: the new session may be lost too); ``state`` moves to the new session."""
    log.warning("session %s lost (%s): replaying %d steps", state.session_id, cause.type, state.t)
    for attempt in range(3):
        created = yield from create_session(state.model, state.version, state.record)
        history_len = state.t
        state.rebind(created)
        rewards: list[F32] = []
        hidden: list[F32] = []
        cell: F32 | None = None
        try:
            for t, chunk in state.replay_plan(x, REPLAY_CHUNK):
                body = {"t": t, "observations": chunk.tolist()}
                data = yield ("POST", state.path + "/steps", body)
                rewards.append(np.asarray(data["rewards"], np.float32).reshape(-1))
                hidden.append(as_rows(data["hidden"], chunk.shape[0]))
                cell = parse_cell(data.get("cell"), hidden[-1].shape[1])
        except SESSION_LOST:
            state.t = history_len
            if attempt == 2:
                raise
            continue
        return state.finish_replay(x, np.concatenate(rewards), np.concatenate(hidden), cell)
    raise AssertionError("unreachable")


def label_session(
    state: SessionState, ret: float, episode_id: str | None, source: str | None
) -> Plan[dict[str, Any]]:
    """Labels a session's episode (created with ``record=True``) with its return
    (``POST /v1/sessions/{id}/label``)."""
    body: dict[str, Any] = {"return": float(ret)}
    if episode_id is not None:
        body["episode_id"] = episode_id
    if source is not None:
        body["source"] = source
    answer: dict[str, Any] = yield ("POST", state.path + "/label", body)
    return answer


def close_session(state: SessionState) -> Plan[dict[str, Any] | None]:
    """Ends the episode (``DELETE``): its summary, or None if the server no longer had it
    (or the session was closed already)."""
    if state.closed:
        return None
    state.closed = True
    try:
        summary: dict[str, Any] = yield ("DELETE", state.path, None)
    except SESSION_LOST:
        return None
    return summary


def vector_body(states: Sequence[SessionState], x: F32) -> dict[str, Any]:
    """The body of one ``POST /v1/steps`` for B sessions (x (B, D)); raises on a bad shape."""
    if x.ndim != 2 or x.shape[0] != len(states):
        raise ValueError(f"expected observations of shape ({len(states)}, D), got {x.shape}")
    items = [
        {"session_id": s.session_id, "t": s.t, "observation": row}
        for s, row in zip(states, x.tolist(), strict=True)
    ]
    return {"items": items}


def vector_steps(
    states: Sequence[SessionState], x: F32, data: dict[str, Any]
) -> Plan[VectorStepResult]:
    """Reads the answer of a vector step: each session advances by its item. A session the
    server lost or expired is recovered by :func:`replay` (one more call for it); any other
    item error is raised after the other sessions have advanced."""
    hidden_size = states[0].hidden_size if states else 0
    steps: list[StepResult] = []
    failed: APIError | None = None
    for i, (state, answer) in enumerate(zip(states, data["items"], strict=True)):
        obs = x[i : i + 1]  # 1,D
        problem = answer.get("error")
        if problem is None:
            one = {"rewards": [answer["reward"]], "hidden": [answer["hidden"]]}
            result = state.advance(obs, one | {"cell": answer.get("cell"), "t": answer["t"]})
        else:
            error = error_from_problem(int(problem.get("status", 500)), problem)
            if not (isinstance(error, SESSION_LOST) and state.can_recover()):
                failed = failed or error
                continue
            result = yield from replay(state, obs, error)
        steps.append(result)
    if failed is not None:
        raise failed
    return VectorStepResult.from_steps(steps, hidden_size)


# -- stateless scoring and labels ----------------------------------------------------------
def rewards(
    ref: str, trajectories: Sequence[ArrayLike], version: int | None = None
) -> Plan[ScoredTrajectories]:
    """Scores whole trajectories (each (T_i, D)) from the learnt initial state, without a
    session (``POST /v1/rewards``)."""
    name, version = split_ref(ref, version)
    arrays = [as_trajectory(t) for t in trajectories]
    body: dict[str, Any] = {"model": name, "trajectories": [a.tolist() for a in arrays]}
    if version is not None:
        body["version"] = version
    return parse_scored((yield ("POST", "/v1/rewards", body)), [len(a) for a in arrays])


def label(
    ref: str,
    observations: ArrayLike,
    ret: float,
    episode_id: str | None = None,
    source: str | None = None,
) -> Plan[dict[str, Any]]:
    """Stores a trajectory and its return as a training label (``POST /v1/labels``); an
    ``episode_id`` is made up when none is given, so a resend cannot store it twice."""
    body: dict[str, Any] = {
        "model": ref,
        "observations": as_observations(observations).tolist(),
        "return": float(ret),
        "episode_id": episode_id if episode_id is not None else uuid.uuid4().hex,
    }
    if source is not None:
        body["source"] = source
    answer: dict[str, Any] = yield ("POST", "/v1/labels", body)
    return answer


def label_stats() -> Plan[dict[str, Any]]:
    """``GET /v1/labels/stats``."""
    stats: dict[str, Any] = yield ("GET", "/v1/labels/stats", None)
    return stats
