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
from collections.abc import Awaitable, Callable, Generator, Iterator, Mapping, Sequence
from typing import Any, TypeVar
from urllib.parse import quote, urlencode

import numpy as np
from numpy.typing import ArrayLike

from spectator.client.errors import (
    SESSION_LOST,
    TYPE_PREFIX,
    APIError,
    PayloadTooLarge,
    SpectatorError,
    error_from_problem,
)
from spectator.client.session_state import SessionState
from spectator.client.wire import (
    F32,
    ModelInfo,
    ModelVersion,
    QueryResult,
    ScoredTrajectories,
    StepResult,
    VectorStepResult,
    as_observations,
    as_rows,
    as_trajectory,
    dumps,
    parse_cell,
    parse_model_version,
    parse_queries,
    parse_scored,
    parse_std,
)

__all__ = [
    "BATCH_BYTES",
    "BATCH_ITEMS",
    "REPLAY_CHUNK",
    "Plan",
    "add_episodes",
    "arun",
    "batches",
    "close_session",
    "create_session",
    "create_task",
    "episode_items",
    "episode_ref",
    "is_problem",
    "label",
    "label_batch",
    "label_episode",
    "label_items",
    "label_session",
    "label_stats",
    "label_task",
    "model",
    "model_path",
    "models",
    "post_items",
    "prefer",
    "prefer_many",
    "preference_items",
    "queries",
    "rate",
    "rate_many",
    "rating_items",
    "ready",
    "replay",
    "rewards",
    "run",
    "set_scale",
    "split_ref",
    "step",
    "task",
    "task_path",
    "tasks",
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
#: Most items in one batch call (``POST /v1/episodes`` and ``POST /v1/labels``: 1..1000).
BATCH_ITEMS = 1000
#: Most bytes of encoded items in one batch call: under the server's default body limit
#: (1 MiB, ``max_body_bytes``). A server with a smaller limit answers 413, and the batch is
#: then split in halves (:func:`post_items`).
BATCH_BYTES = 768 * 1024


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
        # ASCII digits only: str.isdigit() also takes '²' (int() refuses it) and '٢' (2).
        if not (pinned.isascii() and pinned.isdigit()) or int(pinned) < 1:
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
        stds: list[F32 | None] = []  # an ensemble's reward std per chunk (None: a single model)
        cell: F32 | None = None
        try:
            for t, chunk in state.replay_plan(x, REPLAY_CHUNK):
                body = {"t": t, "observations": chunk.tolist()}
                data = yield ("POST", state.path + "/steps", body)
                rewards.append(np.asarray(data["rewards"], np.float32).reshape(-1))
                hidden.append(as_rows(data["hidden"], chunk.shape[0]))
                stds.append(parse_std(data, chunk.shape[0]))
                cell = parse_cell(data.get("cell"), hidden[-1].shape[1])
        except SESSION_LOST:
            state.t = history_len
            if attempt == 2:
                raise
            continue
        known = [s for s in stds if s is not None]
        reward_std = np.concatenate(known) if stds and len(known) == len(stds) else None
        return state.finish_replay(
            x, np.concatenate(rewards), np.concatenate(hidden), cell, reward_std
        )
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
            one |= {"cell": answer.get("cell"), "t": answer["t"]}
            if answer.get("reward_std") is not None:  # an ensemble's session
                one["reward_std"] = [answer["reward_std"]]
            result = state.advance(obs, one)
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


# -- tasks, stored episodes and labels by task -----------------------------------------------
def task_path(name: str) -> str:
    """``GET /v1/tasks/{name}``."""
    return "/v1/tasks/" + quote(name, safe="")


def create_task(
    name: str,
    obs_dim: int,
    obs_names: Sequence[str] | None = None,
    description: str | None = None,
) -> Plan[dict[str, Any]]:
    """Creates a user task (``POST /v1/tasks``); the same spec again is not an error.

    Args:
        name: the task's name (``^[a-z][a-z0-9_]{0,63}$``, not a built-in task's).
        obs_dim: D, the length of one observation (1..4096).
        obs_names: D unique names of the observation's dimensions.
        description: free text (at most 2000 characters).

    Returns:
        The task object, as :func:`task` reads it.
    """
    body: dict[str, Any] = {"name": name, "obs_dim": int(obs_dim)}
    if obs_names is not None:
        body["obs_names"] = [str(n) for n in obs_names]
    if description is not None:
        body["description"] = description
    answer: dict[str, Any] = yield ("POST", "/v1/tasks", body)
    inner = answer.get("task")
    return dict(inner) if isinstance(inner, dict) else answer  # {"task": {...}} or the object


def tasks() -> Plan[list[dict[str, Any]]]:
    """Every task, built-in first and then the user's by name (``GET /v1/tasks``)."""
    data = yield ("GET", "/v1/tasks", None)
    return [dict(t) for t in data["tasks"]]


def task(name: str) -> Plan[dict[str, Any]]:
    """One task's spec and counts (``GET /v1/tasks/{name}``)."""
    data: dict[str, Any] = yield ("GET", task_path(name), None)
    return data


def is_problem(item: Mapping[str, Any]) -> bool:
    """Whether an item of a batch answer is a problem object (``{type, title, status,
    detail}``) rather than a result (results carry no ``type``).

    Example:
        >>> is_problem({"type": "urn:spectator:problem:task-not-found", "status": 404})
        True
        >>> is_problem({"episode_id": "e1", "task": "key", "steps": 3, "duplicate": False})
        False
    """
    return "type" in item and "status" in item


def episode_items(
    task: str, episodes: Sequence[ArrayLike | Mapping[str, Any]], source: str
) -> list[dict[str, Any]]:
    """The items of ``POST /v1/episodes`` for ``episodes`` of ``task``.

    Each episode is a (T, D) array or a dict ``{observations, episode_id?, source?}``. An
    ``episode_id`` is made up where none is given (a uuid4's hex), so that a resent batch
    stores each episode once.

    Example:
        >>> [item] = episode_items("pick", [{"observations": [[0.5]], "episode_id": "e1"}], "api")
        >>> item
        {'task': 'pick', 'observations': [[0.5]], 'episode_id': 'e1', 'source': 'api'}
    """
    items = []
    for i, episode in enumerate(episodes):
        fields: Mapping[str, Any]
        if isinstance(episode, Mapping):
            unknown = set(episode) - {"observations", "episode_id", "source"}
            if unknown or "observations" not in episode:
                raise ValueError(
                    f"episode {i}: expected {{observations, episode_id?, source?}}, got keys "
                    f"{sorted(episode)} (labels go through label_task or label_batch)"
                )
            fields = episode
        else:
            fields = {"observations": episode}
        episode_id = fields.get("episode_id")
        items.append(
            {
                "task": task,
                "observations": as_trajectory(fields["observations"]).tolist(),
                "episode_id": str(episode_id) if episode_id is not None else uuid.uuid4().hex,
                "source": str(fields.get("source") or source),
            }
        )
    return items


def label_items(items: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The items of a batch ``POST /v1/labels``, in any of its three forms: model
    ``{model, observations, return, …}``, task ``{task, observations, return, …}`` and
    episode ``{episode_id, return, source?}``.

    Observations become JSON lists and returns floats; an item with observations and no
    ``episode_id`` gets one made up, so that a resent batch stores it once.

    Example:
        >>> label_items([{"episode_id": "e1", "return": 2}])
        [{'episode_id': 'e1', 'return': 2.0}]
    """
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise TypeError(f"label {i}: expected a dict, got {type(item).__name__}")
        body = dict(item)
        if "observations" in body:
            body["observations"] = as_trajectory(body["observations"]).tolist()
            if body.get("episode_id") is None:
                body["episode_id"] = uuid.uuid4().hex
        if "return" in body:
            body["return"] = float(body["return"])
        out.append(body)
    return out


def batches(
    items: Sequence[dict[str, Any]], max_items: int = BATCH_ITEMS, max_bytes: int = BATCH_BYTES
) -> Iterator[list[dict[str, Any]]]:
    """``items`` in order, cut into batches of at most ``max_items`` items and (unless one
    item alone is larger) ``max_bytes`` bytes of JSON.

    Example:
        >>> [len(b) for b in batches([{"i": i} for i in range(5)], max_items=2)]
        [2, 2, 1]
    """
    batch: list[dict[str, Any]] = []
    size = 0
    for item in items:
        n = len(dumps(item)) + 1
        if batch and (len(batch) >= max_items or size + n > max_bytes):
            yield batch
            batch, size = [], 0
        batch.append(item)
        size += n
    if batch:
        yield batch


def _problem_of(error: APIError) -> dict[str, Any]:
    """An error answer as a batch item's problem object."""
    problem = dict(error.problem)
    problem.setdefault("type", TYPE_PREFIX + "body-too-large")
    problem.setdefault("title", error.title or "Request body too large")
    problem.setdefault("status", error.status)
    problem.setdefault("detail", error.detail)
    return problem


def _post_batch(path: str, key: str, batch: list[dict[str, Any]]) -> Plan[list[dict[str, Any]]]:
    try:
        answer = yield ("POST", path, {key: batch})
    except PayloadTooLarge as exc:
        if len(batch) == 1:  # this item alone is over the server's limit
            return [_problem_of(exc)]
        half = len(batch) // 2
        first = yield from _post_batch(path, key, batch[:half])
        return first + (yield from _post_batch(path, key, batch[half:]))
    results = [dict(item) for item in answer["items"]]
    if len(results) != len(batch):
        raise ValueError(f"POST {path}: {len(batch)} items sent, {len(results)} answered")
    return results


def post_items(path: str, key: str, items: Sequence[dict[str, Any]]) -> Plan[list[dict[str, Any]]]:
    """Sends ``items`` as batch calls ``POST path {key: [...]}`` (:func:`batches`); returns
    one result or problem object per item, in order.

    A batch the server finds too large (413) is split in halves and sent again; an item too
    large on its own gets the 413's problem as its result. Other errors of a whole call
    (401, 422 for the body, transport failures after the retries) are raised; the batches
    sent before stay stored, and sending everything again stores each item once.
    """
    results: list[dict[str, Any]] = []
    for batch in batches(items):
        results.extend((yield from _post_batch(path, key, batch)))
    return results


def add_episodes(
    task: str, episodes: Sequence[ArrayLike | Mapping[str, Any]], source: str = "api"
) -> Plan[list[dict[str, Any]]]:
    """Stores unlabelled episodes of ``task`` (``POST /v1/episodes``, batch form): one
    result ``{episode_id, task, steps, source, created_at, duplicate}`` or problem object
    per episode (:func:`episode_items`, :func:`post_items`)."""
    if isinstance(episodes, np.ndarray) and episodes.ndim != 3:
        raise TypeError(
            f"episodes: expected a list of (T, D) arrays or dicts (or one (N, T, D) array), "
            f"got an array of shape {episodes.shape}"
        )
    return (
        yield from post_items("/v1/episodes", "episodes", episode_items(task, episodes, source))
    )


def label_task(
    task: str,
    observations: ArrayLike,
    ret: float,
    episode_id: str | None = None,
    source: str = "api",
) -> Plan[dict[str, Any]]:
    """Stores an episode of ``task`` and its return in one call (``POST /v1/labels``, task
    form); an ``episode_id`` is made up when none is given."""
    body: dict[str, Any] = {
        "task": task,
        "observations": as_trajectory(observations).tolist(),
        "return": float(ret),
        "episode_id": episode_id if episode_id is not None else uuid.uuid4().hex,
        "source": source,
    }
    answer: dict[str, Any] = yield ("POST", "/v1/labels", body)
    return answer


def label_episode(episode_id: str, ret: float, source: str = "api") -> Plan[dict[str, Any]]:
    """Labels an episode stored earlier (``POST /v1/labels``, episode form), e.g. a recorded
    session that has ended (its episode id is the session id)."""
    body = {"episode_id": str(episode_id), "return": float(ret), "source": source}
    answer: dict[str, Any] = yield ("POST", "/v1/labels", body)
    return answer


def label_batch(items: Sequence[Mapping[str, Any]]) -> Plan[dict[str, Any]]:
    """Labels in batch calls (``POST /v1/labels {"labels": [...]}``, :func:`label_items`):
    ``{"items": [result or problem, ...], "errors": n}`` over all of them."""
    results = yield from post_items("/v1/labels", "labels", label_items(items))
    return {"items": results, "errors": sum(1 for r in results if is_problem(r))}


# -- preferences, ratings and rating scales ----------------------------------------------------
#: An episode a preference or a rating refers to: a stored episode's id, or its observations.
Episode = str | ArrayLike


def episode_ref(episode: Episode) -> str | list[list[float]]:
    """A stored episode's id as it is, or an episode's observations (T, D) as JSON rows.

    Example:
        >>> episode_ref("run7-ep3"), episode_ref([[0.5, 1]])
        ('run7-ep3', [[0.5, 1.0]])
    """
    if isinstance(episode, str):
        return episode
    rows: list[list[float]] = as_trajectory(episode).tolist()
    return rows


def _rating(value: Any) -> str | int:
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"rating: a level's name or index, got {value!r}")
    return int(value)


def preference_items(
    task: str, items: Sequence[Mapping[str, Any] | Sequence[Any]], source: str | None = None
) -> list[dict[str, Any]]:
    """The items of ``POST /v1/preferences {"preferences": [...]}``: each a dict ``{a, b,
    preferred, source?, preference_id?, task?}`` or a tuple ``(a, b, preferred)``; ``a`` and
    ``b`` episode ids or observations. A ``preference_id`` is made up where none is given,
    so that a resent batch stores each preference once.

    Example:
        >>> [item] = preference_items("pick", [("e1", "e2", "a")])
        >>> {k: v for k, v in item.items() if k != "preference_id"}
        {'task': 'pick', 'a': 'e1', 'b': 'e2', 'preferred': 'a'}
    """
    out = []
    for i, item in enumerate(items):
        if isinstance(item, Mapping):
            fields = dict(item)
            unknown = set(fields) - {"task", "a", "b", "preferred", "source", "preference_id"}
            if unknown or not {"a", "b", "preferred"} <= set(fields):
                raise ValueError(
                    f"preference {i}: expected {{a, b, preferred, source?, preference_id?}}, "
                    f"got keys {sorted(fields)}"
                )
        elif isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 3:
            fields = dict(zip(("a", "b", "preferred"), item, strict=True))
        else:
            raise TypeError(f"preference {i}: expected a dict or (a, b, preferred), got {item!r}")
        body: dict[str, Any] = {
            "task": str(fields.get("task") or task),
            "a": episode_ref(fields["a"]),
            "b": episode_ref(fields["b"]),
            "preferred": str(fields["preferred"]),
        }
        chosen = fields.get("source") or source
        if chosen is not None:
            body["source"] = str(chosen)
        preference_id = fields.get("preference_id")
        body["preference_id"] = str(preference_id) if preference_id else uuid.uuid4().hex
        out.append(body)
    return out


def prefer(
    task: str,
    a: Episode,
    b: Episode,
    preferred: str,
    source: str | None = None,
    preference_id: str | None = None,
) -> Plan[dict[str, Any]]:
    """Stores a preference between episodes ``a`` and ``b`` of ``task`` (``POST
    /v1/preferences``); a ``preference_id`` is made up when none is given, so a resend
    cannot store it twice."""
    fields = {"a": a, "b": b, "preferred": preferred, "source": source}
    (body,) = preference_items(task, [fields | {"preference_id": preference_id}])
    answer: dict[str, Any] = yield ("POST", "/v1/preferences", body)
    return answer


def prefer_many(
    task: str, items: Sequence[Mapping[str, Any] | Sequence[Any]], source: str | None = None
) -> Plan[dict[str, Any]]:
    """Preferences in batch calls (``POST /v1/preferences {"preferences": [...]}``,
    :func:`preference_items`): ``{"items": [result or problem, ...], "errors": n}``."""
    results = yield from post_items(
        "/v1/preferences", "preferences", preference_items(task, items, source)
    )
    return {"items": results, "errors": sum(1 for r in results if is_problem(r))}


def rating_items(
    task: str, items: Sequence[Mapping[str, Any] | Sequence[Any]], source: str | None = None
) -> list[dict[str, Any]]:
    """The items of ``POST /v1/ratings {"ratings": [...]}``: each a dict ``{episode, rating,
    source?, task?}`` (or ``{episode_id | observations, rating, …}``) or a tuple
    ``(episode, rating)``; ``episode`` an episode id or observations, ``rating`` a level's
    name or index.

    Example:
        >>> rating_items("pick", [("e1", "good"), ([[0.5]], 0)])
        [{'task': 'pick', 'episode_id': 'e1', 'rating': 'good'},
         {'task': 'pick', 'observations': [[0.5]], 'rating': 0}]
    """
    out = []
    for i, item in enumerate(items):
        if isinstance(item, Mapping):
            fields = dict(item)
            allowed = {"task", "episode", "episode_id", "observations", "rating", "source"}
            unknown = set(fields) - allowed
            if unknown or "rating" not in fields:
                raise ValueError(
                    f"rating {i}: expected {{episode, rating, source?}}, got keys {sorted(fields)}"
                )
        elif isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 2:
            fields = {"episode": item[0], "rating": item[1]}
        else:
            raise TypeError(f"rating {i}: expected a dict or (episode, rating), got {item!r}")
        body: dict[str, Any] = {"task": str(fields.get("task") or task)}
        if "episode" in fields:
            ref = episode_ref(fields["episode"])
            body["episode_id" if isinstance(ref, str) else "observations"] = ref
        if fields.get("episode_id") is not None:
            body["episode_id"] = str(fields["episode_id"])
        if fields.get("observations") is not None:
            body["observations"] = as_trajectory(fields["observations"]).tolist()
        body["rating"] = _rating(fields["rating"])
        chosen = fields.get("source") or source
        if chosen is not None:
            body["source"] = str(chosen)
        out.append(body)
    return out


def rate(
    task: str, episode: Episode, rating: str | int, source: str | None = None
) -> Plan[dict[str, Any]]:
    """Rates ``episode`` of ``task`` on the task's scale (``POST /v1/ratings``); an episode
    sent as observations is stored under an id made from its content, so a resend stores
    it once."""
    (body,) = rating_items(task, [{"episode": episode, "rating": rating, "source": source}])
    answer: dict[str, Any] = yield ("POST", "/v1/ratings", body)
    return answer


def rate_many(
    task: str, items: Sequence[Mapping[str, Any] | Sequence[Any]], source: str | None = None
) -> Plan[dict[str, Any]]:
    """Ratings in batch calls (``POST /v1/ratings {"ratings": [...]}``, :func:`rating_items`):
    ``{"items": [result or problem, ...], "errors": n}``."""
    results = yield from post_items("/v1/ratings", "ratings", rating_items(task, items, source))
    return {"items": results, "errors": sum(1 for r in results if is_problem(r))}


def set_scale(task: str, scale: Sequence[str]) -> Plan[dict[str, Any]]:
    """Sets ``task``'s rating scale, worst level first (``PUT /v1/tasks/{name}/scale``);
    the same scale again is not an error."""
    if isinstance(scale, str):
        raise TypeError("scale: a sequence of level names, worst first, not one string")
    body = {"scale": [str(level) for level in scale]}
    answer: dict[str, Any] = yield ("PUT", task_path(task) + "/scale", body)
    return answer


# -- active queries ----------------------------------------------------------------------------
def queries(
    task: str,
    kind: str = "return",
    n: int = 10,
    strategy: str = "disagreement",
    model: str | None = None,
    seed: int | None = None,
) -> Plan[QueryResult]:
    """The stored episodes (or pairs) of ``task`` most worth labelling next
    (``GET /v1/queries``).

    Example:
        >>> answer = {"task": "key", "kind": "preference", "strategy": "random", "model": None,
        ...     "version": None, "seed": 3, "candidates": 1, "unlabelled": 1,
        ...     "items": [{"a": "e1", "b": "e2", "score": None}]}
        >>> run(queries("key", "preference", 1, strategy="random"), lambda *call: answer).pairs
        [('e1', 'e2')]
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise TypeError(f"n: the number of proposals, an integer, got {n!r}")
    params: dict[str, Any] = {"task": task, "kind": kind, "n": int(n), "strategy": strategy}
    if model is not None:
        params["model"] = model
    if seed is not None:
        params["seed"] = int(seed)
    return parse_queries((yield ("GET", "/v1/queries?" + urlencode(params), None)))
