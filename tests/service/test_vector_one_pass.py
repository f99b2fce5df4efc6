"""``POST /v1/steps``'s one pass (``spectator.service.vector_step``) answers exactly as the item
by item path does, and a step is one Redis round trip.

Two apps with the same settings, clock and sessions, one as served and one whose vector steps
take the item by item path only (``SessionService.step_vector(..., one_pass=False)``), get the
same generated vectors in lockstep, called in-process through ASGI: many environments, of a
single model, an ensemble, a model without an LSTM (hidden size 0) or several models at
once, recorded sessions among them, and requests with defects anywhere in the vector (an
unknown or malformed id, a step index behind or ahead, the same session twice, a row of the
wrong length, a value float32 cannot hold, one the model cannot score, a whole request sent
again as a retry), on the memory store (with a byte budget that refuses steps midway too)
and on Redis. Each answer must be the same bytes, and at the end the sessions, their recorded
observations and the metrics' counters must agree.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from service_helpers import FakeClock, counters, make_model

from spectator.models import EnsembleRewardModel, save_checkpoint
from spectator.service import Settings, create_app
from spectator.service.api.routes.steps import vector_json
from spectator.service.metrics import Metrics
from spectator.service.problem import ProblemError
from spectator.service.session_record import StepAnswer
from spectator.service.vector_step import SteppedRows, VectorAnswer

MODELS = ("key-csc", "door-csc", "key-ens-csc", "toggle-isnn")
JSON = [(b"content-type", b"application/json")]
Answer = tuple[int, list[tuple[bytes, bytes]], bytes]


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("one-pass")
    names = ("x", "y")
    for name, seed in (("key-csc", 7), ("door-csc", 11)):
        save_checkpoint(
            make_model("csc", "nav2d", seed=seed, obs_names=names),
            root / name / "v1.safetensors",
            task=name.split("-")[0],
        )
    members = [make_model("csc", "nav2d", seed=s, obs_names=names) for s in (1, 2, 3)]
    save_checkpoint(
        EnsembleRewardModel(members), root / "key-ens-csc" / "v1.safetensors", task="key"
    )
    save_checkpoint(
        make_model("isnn", seed=3, obs_names=names),
        root / "toggle-isnn" / "v1.safetensors",
        task="toggle",
    )
    return root


async def _call(app: Any, body: bytes) -> Answer:
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/v1/steps",
        "raw_path": b"/v1/steps",
        "root_path": "",
        "query_string": b"",
        "headers": [(b"host", b"127.0.0.1:8000"), *JSON],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
        "state": {},
    }
    messages = [{"type": "http.request", "body": body, "more_body": False}]
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    await app(scope, receive, send)
    start = next(m for m in sent if m["type"] == "http.response.start")
    content = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], list(start["headers"]), content


class Twins:
    """The app as served and one whose vector steps go item by item, with the same sessions."""

    def __init__(self, models_dir: Path, store: str, prefix: str) -> None:
        self.clock = FakeClock()
        values: dict[str, Any] = {
            "models_dir": models_dir,
            "poll_interval_s": 0,
            "session_store": store,
            "large_body_bytes": 8192,  # vectors of over ~100 items: the route's path
            "max_label_steps": 6,
        }
        self.loop = asyncio.new_event_loop()
        self.apps = []
        for k in range(2):
            app = create_app(Settings(**values, redis_prefix=f"{prefix}{k}:"), clock=self.clock)
            app.state.spectator.registry.scan()
            self.apps.append(app)
        plain = self.apps[1].state.spectator.sessions
        one_pass = plain.step_vector

        async def item_by_item(*columns: Any) -> VectorAnswer:
            return await one_pass(*columns, one_pass=False)

        plain.step_vector = item_by_item
        self.by_model: dict[str, list[str]] = {}
        for model in MODELS:
            count = 40 if model == "key-csc" else 12
            for k in range(count):
                rec = self.run(
                    self.apps[0].state.spectator.sessions.create(model, None, k % 4 == 1)
                )
                self.run(self.apps[1].state.spectator.store.create(rec))
                self.by_model.setdefault(model, []).append(rec.session_id)
        self.sessions = [s for ids in self.by_model.values() for s in ids]
        self.last = b'{"items": []}'

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def t(self, session_id: str) -> int:
        rec = self.apps[0].state.spectator.store.peek(session_id)
        if rec is None:
            rec = self.run(self.apps[0].state.spectator.store.get(session_id))
        return rec.t

    def both(self, body: bytes) -> Answer:
        fast = self.run(_call(self.apps[0], body))
        plain = self.run(_call(self.apps[1], body))
        assert fast == plain, body
        self.clock.advance(0.25)
        self.last = body
        return fast

    def close(self) -> None:
        for app in self.apps:
            self.run(app.state.spectator.store.close())
        self.loop.close()


def _same_end(twins: Twins) -> None:
    """The sessions, their recorded observations and the metrics' counters agree."""
    for session_id in twins.sessions:
        stores = [app.state.spectator.store for app in twins.apps]
        recs = [twins.run(store.get(session_id)) for store in stores]
        assert recs[0] == recs[1]
        if recs[0].record:
            assert twins.run(stores[0].recorded(session_id)) == twins.run(
                stores[1].recorded(session_id)
            )
    assert counters(twins.apps[0]) == counters(twins.apps[1])


@pytest.fixture(params=["memory", "memory-budget", "redis"])
def twins(request: pytest.FixtureRequest, models_dir: Path) -> Iterator[Twins]:
    store, prefix = "memory", "unused:"
    if request.param == "redis":
        store = request.getfixturevalue("redis_url")
        prefix = request.getfixturevalue("redis_prefix")
    made = Twins(models_dir, store, prefix)
    if request.param == "memory-budget":
        # A budget a little over what the sessions hold: steps that grow a session's bytes
        # (a first answer, recorded observations) are refused once it is spent.
        for app in made.apps:
            store_ = app.state.spectator.store
            store_.max_bytes = made.run(store_.used_bytes()) + 600
    yield made
    _same_end(made)
    made.close()


GOOD = st.floats(-5, 5, allow_nan=False, width=32)
NUMBERS = st.one_of(
    GOOD,
    st.sampled_from([0.0, -0.0, 1e-45, 5e-324, 1.5, -3.25]),
    st.integers(-(2**40), 2**40),
)
DEFECTS = [
    "unknown",
    "malformed id",
    "behind",
    "ahead",
    "twice",
    "short row",
    "too large for float32",
    "too large for the model",
    "other model",
]


@st.composite
def _vector(draw: Any, twins: Twins) -> bytes:
    if draw(st.integers(0, 9)) == 0:
        return twins.last  # the whole request again: a retry of every item
    model = draw(st.sampled_from(MODELS))
    pool = twins.by_model[model]
    size = draw(st.sampled_from([1, 2, 5, len(pool) // 2, len(pool)]))
    chosen = draw(st.permutations(pool))[:size]
    items: list[dict[str, Any]] = [
        {
            "session_id": s,
            "t": twins.t(s),
            "observation": draw(st.lists(NUMBERS, min_size=2, max_size=2)),
        }
        for s in chosen
    ]
    for defect in draw(st.lists(st.sampled_from(DEFECTS), max_size=2)):
        k = draw(st.integers(0, len(items) - 1))
        item = items[k]
        if defect == "unknown":
            item["session_id"] = "unknown-session-0001"
        elif defect == "malformed id":
            item["session_id"] = "no!"
        elif defect == "behind":
            item["t"] = max(0, item["t"] - 1)
        elif defect == "ahead":
            item["t"] += 2
        elif defect == "twice":
            items.insert(k + 1, {**item, "t": item["t"] + 1})
        elif defect == "short row":
            item["observation"] = item["observation"][:1]
        elif defect == "too large for float32":
            item["observation"] = [1e39, 0.5]
        elif defect == "too large for the model":
            item["observation"] = [3e38, -3e38]
        else:
            other = draw(st.sampled_from([m for m in MODELS if m != model]))
            session_id = draw(st.sampled_from(twins.by_model[other]))
            items.insert(
                k, {"session_id": session_id, "t": twins.t(session_id), "observation": [0.5, 0.5]}
            )
    return json.dumps({"items": items}).encode()


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_generated_vectors_get_the_same_answer_on_both_paths(twins: Twins, data: Any) -> None:
    twins.both(data.draw(_vector(twins)))


def test_long_vectors_match_too(models_dir: Path) -> None:
    """300 items (the one pass's maths in the large-request thread; the body over
    large_body_bytes, so the route answers), then the same request as a retry."""
    twins = Twins(models_dir, "memory", "unused:")
    try:
        for _ in range(260):
            rec = twins.run(twins.apps[0].state.spectator.sessions.create("key-csc", None, False))
            twins.run(twins.apps[1].state.spectator.store.create(rec))
            twins.by_model["key-csc"].append(rec.session_id)
            twins.sessions.append(rec.session_id)
        pool = twins.by_model["key-csc"]
        rng = np.random.default_rng(0)
        for _ in range(3):
            items = [
                {"session_id": s, "t": twins.t(s), "observation": rng.normal(size=2).tolist()}
                for s in pool
            ]
            status, _, body = twins.both(json.dumps({"items": items}).encode())
            assert status == 200 and body.endswith(b'"errors":0}')
        twins.both(twins.last)
        _same_end(twins)
    finally:
        twins.close()


def test_a_clean_vector_takes_the_one_pass(models_dir: Path) -> None:
    """The comparisons above pass trivially if the one pass never runs: a vector of distinct
    sessions at their step indices, of each model, is answered by its rows."""
    twins = Twins(models_dir, "memory", "unused:")
    try:
        sessions = twins.apps[0].state.spectator.sessions
        for model in MODELS:
            pool = twins.by_model[model]
            answer = twins.run(
                sessions.step_vector(pool, [0] * len(pool), [[0.5, 0.25]] * len(pool))
            )
            assert answer.rows is not None and answer.results == [None] * len(pool)
            again = twins.run(
                sessions.step_vector(pool, [0] * len(pool), [[0.5, 0.25]] * len(pool))
            )
            assert again.rows is None  # retries: item by item
            assert all(isinstance(a, StepAnswer) and a.replayed for a in again.answers())
    finally:
        twins.close()


# -- the answer's JSON -------------------------------------------------------------------------
def _reference(session_ids: list[str], answers: list[StepAnswer | ProblemError]) -> bytes:
    """The answer as the service wrote it before the one pass: one orjson call."""
    out: list[dict[str, Any]] = []
    errors = 0
    for session_id, result in zip(session_ids, answers, strict=True):
        if isinstance(result, ProblemError):
            errors += 1
            out.append({"session_id": session_id, "error": result.body()})
            continue
        item: dict[str, Any] = {
            "session_id": session_id,
            "reward": result.rewards[0],
            "hidden": result.hidden[0],
            "cell": result.cell,
            "t": result.t,
        }
        if result.reward_std is not None:
            item["reward_std"] = result.reward_std[0]
        out.append(item)
    return orjson.dumps({"items": out, "errors": errors}, option=orjson.OPT_SERIALIZE_NUMPY)


FLOAT32 = st.one_of(
    st.floats(width=32, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 1e-45, 1.1754944e-38, 3.4028235e38, 0.1, 1 / 3]),
)


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 40),
    hidden=st.sampled_from([0, 1, 2, 6]),
    std=st.booleans(),
    problems=st.lists(st.integers(0, 39), max_size=4),
    data=st.data(),
)
def test_the_rows_are_written_as_orjson_writes_the_answers(
    n: int, hidden: int, std: bool, problems: list[int], data: Any
) -> None:
    values = st.lists(FLOAT32, min_size=n * (1 + 2 * hidden), max_size=n * (1 + 2 * hidden))
    flat = np.asarray(data.draw(values), np.float32)
    rewards, flat = flat[:n], flat[n:]
    h, flat = flat[: n * hidden].reshape(n, hidden), flat[n * hidden :]
    c, flat = flat[: n * hidden].reshape(n, hidden), flat[n * hidden :]
    spread = np.abs(rewards[::-1]).copy() if std else None
    rows = SteppedRows(rewards, h, c, [k + 3 for k in range(n)], spread)
    results: list[StepAnswer | ProblemError | None] = [None] * n
    for k in problems:
        if k < n:
            results[k] = ProblemError("step-out-of-order", f"item {k} \u00e9", expected_t=k)
    answer = VectorAnswer(results, rows)
    session_ids = [f"session-{k:04d}-abc" for k in range(n)]
    expected = _reference(session_ids, answer.answers())
    assert vector_json(Metrics(), session_ids, answer) == expected
    # the item by item path's answers (StepAnswers, no rows) are written the same
    assert vector_json(Metrics(), session_ids, VectorAnswer(list(answer.answers()))) == expected


# -- Redis round trips -------------------------------------------------------------------------
def test_a_step_and_a_vector_step_are_one_redis_round_trip_each(
    make_client: Any, redis_url: str, redis_prefix: str
) -> None:
    """A step of a session this worker last wrote is one script call (its copy of the record
    is confirmed by the write's check-and-set); a vector step of such sessions is one call for
    the whole vector, not one per environment."""
    client = make_client(session_store=redis_url, redis_prefix=redis_prefix)
    store = client.app.state.spectator.store
    sent: list[str] = []
    wire, redis_py = store._wire, store._redis
    assert wire is not None
    wire_call, redis_call = wire.call, redis_py.execute_command

    async def on_wire(*args: Any) -> Any:
        sent.append(f"wire {args[0]}")
        return await wire_call(*args)

    async def on_redis_py(*args: Any, **kwargs: Any) -> Any:
        sent.append(f"redis-py {args[0]}")
        return await redis_call(*args, **kwargs)

    wire.call = on_wire
    redis_py.execute_command = on_redis_py
    sids = [
        client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        for _ in range(8)
    ]
    step = {"t": 0, "observations": [[0.5, 0.25]]}
    assert client.post(f"/v1/sessions/{sids[0]}/steps", json=step).status_code == 200  # warm-up
    for t in (1, 2):
        sent.clear()
        step = {"t": t, "observations": [[0.5, 0.25]]}
        assert client.post(f"/v1/sessions/{sids[0]}/steps", json=step).status_code == 200
        assert sent == ["wire EVALSHA"]
    for t in (0, 1):
        sent.clear()
        items = [{"session_id": s, "t": t, "observation": [0.1, 0.2]} for s in sids[1:]]
        answer = client.post("/v1/steps", json={"items": items}).json()
        assert answer["errors"] == 0
        assert sent == ["wire EVALSHA"]
    sent.clear()
    step = {"t": 2, "observations": [[0.5, 0.25]]}
    assert client.post(f"/v1/sessions/{sids[1]}/steps", json=step).status_code == 200
    assert sent == ["wire EVALSHA"]
