"""The per-step routes' fast path (``spectator.service.api.fast_steps.FastSteps``) answers
exactly as the FastAPI routes behind it do.

Two apps with the same settings, clock and sessions, one with the fast path and one without
(the plain FastAPI stack), get the same generated requests in lockstep, called in-process
through ASGI: bodies the schema allows (``StepRequest``, ``VectorStepRequest``: every step
index around each session's, rows of every length, extreme and negative-zero numbers,
integers, members in any order, a body split over several messages) and malformed ones (not
JSON, wrong types, booleans for numbers, extra members, NaN literals, huge integers, empty),
vectors of up to a hundred environments (clean, retried, with errors in the middle),
under every header that matters (Content-Type, Content-Encoding, Content-Length declared past
the limit, tokens) and on paths next to the two routes. Each answer must be the same bytes:
status, every header in order, body. At the end the sessions and the metrics' counters must
agree too.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from service_helpers import FakeClock, counters, make_model

from spectator.models import EnsembleRewardModel, save_checkpoint
from spectator.service import Settings, create_app
from spectator.service.api.fast_steps import FastSteps, vector_items
from spectator.service.api.schemas import StepRequest, VectorStepRequest

TOKEN = "fast-path-token-0123456789"
MODELS = ("key-csc", "key-ens-csc")
Answer = tuple[int, list[tuple[bytes, bytes]], bytes]


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fast-steps")
    names = ("x", "y")
    save_checkpoint(
        make_model("csc", "nav2d", seed=7, obs_names=names),
        root / "key-csc" / "v1.safetensors",
        task="key",
    )
    members = [make_model("csc", "nav2d", seed=s, obs_names=names) for s in (1, 2, 3)]
    save_checkpoint(
        EnsembleRewardModel(members), root / "key-ens-csc" / "v1.safetensors", task="key"
    )
    return root


def _without_fast_path(app: Any) -> Any:
    app.user_middleware = [m for m in app.user_middleware if m.cls is not FastSteps]
    app.middleware_stack = None
    return app


async def _call(
    app: Any, path: str, headers: list[tuple[bytes, bytes]], chunks: list[bytes]
) -> Answer:
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "root_path": "",
        "query_string": b"",
        "headers": [(b"host", b"127.0.0.1:8000"), *headers],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
        "state": {},
    }
    messages = [
        {"type": "http.request", "body": c, "more_body": k < len(chunks) - 1}
        for k, c in enumerate(chunks)
    ]
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    with contextlib.suppress(Exception):  # an internal error: answered, then raised
        await app(scope, receive, send)
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], list(start["headers"]), body


class Pair:
    """The fast app and the plain one, with the same sessions."""

    def __init__(
        self,
        models_dir: Path,
        store: str,
        tokens: bool,
        prefix: str,
        overrides: dict[str, Any] | None = None,
        per_model: int = 1,
    ) -> None:
        self.clock = FakeClock()
        values: dict[str, Any] = {
            "models_dir": models_dir,
            "poll_interval_s": 0,
            "session_store": store,
            "max_body_bytes": 4096,
            "large_body_bytes": 1024,
            "max_steps_per_request": 4,
            "max_items_per_request": 6,
            "max_label_steps": 5,
        } | (overrides or {})
        if tokens:
            values |= {"api_tokens": TOKEN, "auth_scope": "all"}
        self.loop = asyncio.new_event_loop()
        self.apps = []
        for k in range(2):
            app = create_app(Settings(**values, redis_prefix=f"{prefix}{k}:"), clock=self.clock)
            app.state.spectator.registry.scan()
            self.apps.append(app)
        _without_fast_path(self.apps[1])
        self.sessions: list[str] = []
        self.by_model: dict[str, list[str]] = {}
        kinds = [(m, r) for m in MODELS for r in (False, True)] + [(MODELS[0], False)]
        for model, record in kinds * per_model:
            rec = self.run(self.apps[0].state.spectator.sessions.create(model, None, record))
            self.run(self.apps[1].state.spectator.store.create(rec))
            self.sessions.append(rec.session_id)
            self.by_model.setdefault(model, []).append(rec.session_id)

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def t(self, session_id: str, app: int = 0) -> int:
        rec = self.apps[app].state.spectator.store.peek(session_id)
        return rec.t if rec is not None else 0

    def both(self, path: str, headers: list[tuple[bytes, bytes]], chunks: list[bytes]) -> Answer:
        fast = self.run(_call(self.apps[0], path, headers, chunks))
        plain = self.run(_call(self.apps[1], path, headers, chunks))
        assert fast == plain, (path, headers, chunks)
        self.clock.advance(0.25)
        return fast

    def close(self) -> None:
        for app in self.apps:
            self.run(app.state.spectator.store.close())
        self.loop.close()


@pytest.fixture(params=["memory", "redis"])
def pair(request: pytest.FixtureRequest, models_dir: Path) -> Iterator[Pair]:
    store = "memory"
    prefix = "unused:"
    if request.param == "redis":
        store = request.getfixturevalue("redis_url")
        prefix = request.getfixturevalue("redis_prefix")
    made = Pair(models_dir, store, tokens=False, prefix=prefix)
    yield made
    _same_end(made)
    made.close()


def _same_end(pair: Pair) -> None:
    """The sessions and the metrics' counters agree after the requests."""
    for session_id in pair.sessions:
        recs = [pair.run(app.state.spectator.store.get(session_id)) for app in pair.apps]
        assert recs[0] == recs[1]
    assert counters(pair.apps[0]) == counters(pair.apps[1])


# -- what the schema allows -------------------------------------------------------------------
NUMBERS = st.one_of(
    st.floats(-10, 10, allow_nan=False, width=32),
    st.sampled_from([0.0, -0.0, 1e-45, 3.4e38, -3.4028234663852886e38, 1e39, 1e300, 5e-324]),
    st.integers(-(2**60), 2**60),
)
ROW = st.lists(NUMBERS, min_size=0, max_size=3)
JSON = [(b"content-type", b"application/json")]


def _dumps(obj: Any, draw: Any) -> bytes:
    """``obj`` as JSON: members in a drawn order, compact or spaced."""
    if isinstance(obj, dict) and draw(st.booleans()):
        items = list(obj.items())
        order = draw(st.permutations(range(len(items))))
        obj = {items[k][0]: items[k][1] for k in order}
    spaced = draw(st.booleans())
    return json.dumps(obj, separators=(", ", ": ") if spaced else (",", ":")).encode()


def _chunks(body: bytes, draw: Any) -> list[bytes]:
    if len(body) > 2 and draw(st.booleans()):
        cut = draw(st.integers(1, len(body) - 1))
        return [body[:cut], body[cut:]]
    return [body]


def _step_index(pair: Pair, session_id: str, draw: Any) -> int:
    delta = draw(st.sampled_from([-2, -1, 0, 0, 0, 1, 7]))
    return max(0, pair.t(session_id) + delta)


def _valid_step(pair: Pair, draw: Any) -> tuple[str, bytes]:
    session_id = draw(st.sampled_from([*pair.sessions, "unknown-session-0001", "bad!id"]))
    rows = draw(
        st.one_of(
            st.lists(st.lists(st.floats(-5, 5, width=32), min_size=2, max_size=2), max_size=5),
            st.lists(ROW, max_size=3),
        )
    )
    body = _dumps({"t": _step_index(pair, session_id, draw), "observations": rows}, draw)
    StepRequest.model_validate_json(body)  # the schema allows it
    return f"/v1/sessions/{session_id}/steps", body


def _valid_vector(pair: Pair, draw: Any) -> tuple[str, bytes]:
    items = []
    for _ in range(draw(st.integers(0, 7))):
        session_id = draw(st.sampled_from([*pair.sessions, "unknown-session-0001", "x"]))
        row = draw(st.one_of(st.lists(st.floats(-5, 5, width=32), min_size=2, max_size=2), ROW))
        t = _step_index(pair, session_id, draw)
        items.append({"session_id": session_id, "t": t, "observation": row})
    body = _dumps({"items": [_dumps_item(i, draw) for i in items]}, draw)
    VectorStepRequest.model_validate_json(body)
    return "/v1/steps", body


def _dumps_item(item: dict[str, Any], draw: Any) -> Any:
    return json.loads(_dumps(item, draw))  # members reordered; numbers unchanged


MALFORMED_STEP = [
    b"",
    b"{",
    b"[]",
    b"null",
    b'{"t": 0}',
    b'{"observations": [[0, 0]]}',
    b'{"t": true, "observations": [[0, 0]]}',
    b'{"t": 0.0, "observations": [[0, 0]]}',
    b'{"t": "0", "observations": [[0, 0]]}',
    b'{"t": -1, "observations": [[0, 0]]}',
    b'{"t": 0, "observations": [[true, 0]]}',
    b'{"t": 0, "observations": [["0.5", 0]]}',
    b'{"t": 0, "observations": [[NaN, 0]]}',
    b'{"t": 0, "observations": [[Infinity, -Infinity]]}',
    b'{"t": 0, "observations": [[1e400, 0]]}',
    b'{"t": 0, "observations": [[0, 0]], "extra": 1}',
    b'{"t": 0, "observations": [0, 0]}',
    b'{"t": 0, "observations": [[[0], 0]]}',
    b'{"t": 18446744073709551616, "observations": [[0, 0]]}',
    b'{"t": 0, "observations": [[18446744073709551616, 0]]}',
    b'{"t": 0, "t": 1, "observations": [[0, 0]]}',
    b'\xef\xbb\xbf{"t": 0, "observations": [[0, 0]]}',
    b'{"t": 0, "observations": [["\\ud800", 0]]}',
    b'{"t": 0, "observations": [[0, 0]]} trailing',
]
MALFORMED_VECTOR = [
    b"",
    b"{}",
    b'{"items": {}}',
    b'{"items": [1]}',
    b'{"items": [{"session_id": 1, "t": 0, "observation": [0, 0]}]}',
    b'{"items": [{"session_id": "abcdefgh", "t": false, "observation": [0, 0]}]}',
    b'{"items": [{"session_id": "abcdefgh", "t": 0, "observation": [false, 0]}]}',
    b'{"items": [{"session_id": "abcdefgh", "t": 0, "observation": [0, 0], "x": 0}]}',
    b'{"items": [{"session_id": "abcdefgh", "t": 0}]}',
    b'{"items": [], "more": []}',
    b'{"items": [{"session_id": "abcdefgh", "t": 0, "observation": [NaN, 0]}]}',
    b'{"items": [{"session_id": "abcdefgh", "t": 0, "observation": [9007199254740993, 0]}]}',
    b'{"items": [{"session_id": "\\ud800", "t": 0, "observation": [0, 0]}]}',
]
HEADERS = st.sampled_from(
    [
        JSON,
        [],
        [(b"content-type", b"application/json; charset=utf-8")],
        [(b"content-type", b"application/problem+json")],
        [(b"content-type", b"text/plain")],
        [*JSON, (b"content-encoding", b"gzip")],
        [*JSON, (b"content-encoding", b"identity")],
        [*JSON, (b"content-length", b"99999")],
        [*JSON, (b"content-length", b"not-a-number")],
        [(b"content-type", b"text/plain"), (b"content-type", b"application/json")],
    ]
)


@st.composite
def _requests(draw: Any, pair: Pair) -> tuple[str, list[tuple[bytes, bytes]], list[bytes]]:
    kind = draw(st.sampled_from(["step", "vector", "bad step", "bad vector", "path"]))
    if kind == "step":
        path, body = _valid_step(pair, draw)
    elif kind == "vector":
        path, body = _valid_vector(pair, draw)
    elif kind == "bad step":
        session_id = draw(st.sampled_from(pair.sessions))
        path, body = f"/v1/sessions/{session_id}/steps", draw(st.sampled_from(MALFORMED_STEP))
    elif kind == "bad vector":
        path, body = "/v1/steps", draw(st.sampled_from(MALFORMED_VECTOR))
    else:
        session_id = draw(st.sampled_from(pair.sessions))
        path = draw(
            st.sampled_from(
                [
                    "/v1/steps/",
                    "/v1/sessions//steps",
                    f"/v1/sessions/{session_id}/steps/",
                    f"/v1/sessions/a/{session_id}/steps",
                    f"/v1/sessions/{session_id}/stepsx",
                    f"/v1/sessions/{session_id}",
                ]
            )
        )
        body = b'{"t": 0, "observations": [[0, 0]]}'
    headers = draw(HEADERS) if draw(st.integers(0, 3)) == 0 else JSON
    if draw(st.integers(0, 9)) == 0:  # past SPECTATOR_LARGE_BODY_BYTES or the body limit
        body = body[:-1] + b" " * draw(st.sampled_from([1100, 5000])) + body[-1:]
    return path, headers, _chunks(body, draw)


@settings(
    max_examples=250,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_generated_requests_get_the_same_answer_on_both_paths(pair: Pair, data: Any) -> None:
    path, headers, chunks = data.draw(_requests(pair))
    pair.both(path, headers, chunks)


def test_tokens_and_every_step_outcome_match(models_dir: Path) -> None:
    """With tokens for every call: missing, wrong and right tokens; then each outcome of a
    step (advance, retry, conflict, out of order, wrong length, too many, not finite) on a
    single model, an ensemble and a recorded session."""
    made = Pair(models_dir, "memory", tokens=True, prefix="unused:")
    try:
        sid = made.sessions[0]
        body = [b'{"t": 0, "observations": [[0.5, 0.25]]}']
        path = f"/v1/sessions/{sid}/steps"
        for auth in ([], [(b"authorization", b"Bearer wrong-token-0123456789")]):
            assert made.both(path, JSON + auth, body)[0] == 401
        good = [(b"authorization", f"Bearer {TOKEN}".encode())]
        for sid in made.sessions:
            path = f"/v1/sessions/{sid}/steps"
            for raw in (
                b'{"t": 0, "observations": [[0.5, 0.25], [0.1, 0.2]]}',
                b'{"t": 0, "observations": [[0.5, 0.25], [0.1, 0.2]]}',  # the retry
                b'{"t": 0, "observations": [[0.5, 0.2], [0.1, 0.2]]}',  # a conflict
                b'{"t": 5, "observations": [[0.5, 0.2]]}',
                b'{"t": 2, "observations": [[0.5]]}',
                b'{"t": 2, "observations": [[1, 2], [1, 2], [1, 2], [1, 2], [1, 2]]}',
                b'{"t": 2, "observations": [[1e39, 2]]}',
                b'{"t": 2, "observations": [[3e38, -3e38]]}',
                b'{"t": 2, "observations": [[1, 2], [3, 4], [5, 6]]}',  # past max_label_steps
                b'{"t": 5, "observations": [[1, 2]]}',
            ):
                status, _, answer = made.both(path, JSON + good, [raw])
                assert status in (200, 409, 422), answer
        items = [
            {"session_id": s, "t": made.t(s), "observation": [0.5, 0.5]} for s in made.sessions
        ]
        raw = json.dumps({"items": items + items[:1]}).encode()
        assert made.both("/v1/steps", JSON + good, [raw])[0] == 200
        _same_end(made)
    finally:
        made.close()


def test_an_internal_error_is_the_same_500(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    for app in pair.apps:

        async def broken(*args: object, **kwargs: object) -> None:
            raise RuntimeError("a bug")

        monkeypatch.setattr(app.state.spectator.sessions, "step", broken)
    status, headers, _ = pair.both(
        f"/v1/sessions/{pair.sessions[0]}/steps", JSON, [b'{"t": 0, "observations": [[0, 0]]}']
    )
    assert status == 500 and (b"connection", b"close") in headers


def test_the_fast_vector_parse_gives_pydantic_values_or_leaves_the_body_to_it() -> None:
    bodies = [*MALFORMED_VECTOR, b'{"items": []}']
    bodies.append(
        b'{"items": [{"observation": [1, -0.0, 2.5e-3], "t": 3, "session_id": "a\\u00e9b"}]}'
    )
    for raw in bodies:
        fast = vector_items(raw)
        try:
            plain = VectorStepRequest.model_validate_json(raw)
        except ValidationError:
            assert fast is None, raw  # what the schema refuses is never taken
            continue
        if fast is not None:
            assert [(i.session_id, i.t, i.observation) for i in plain.items] == fast
            for item, (_, _, row) in zip(plain.items, fast, strict=True):
                np.testing.assert_array_equal(
                    np.float32(item.observation), np.asarray(row, np.float32)
                )


def test_the_fast_path_answers_steps_itself(models_dir: Path) -> None:
    """Steps are answered by the fast path, not quietly handed to the app behind it (which
    would pass every comparison above); what it refuses to parse is handed on."""
    made = Pair(models_dir, "memory", tokens=False, prefix="unused:")
    try:
        app = made.apps[0]
        sid = made.sessions[0]
        made.run(_call(app, "/v1/steps", JSON, [b'{"items": []}']))  # builds the stack
        fast = app.middleware_stack
        while not isinstance(fast, FastSteps):  # Starlette's error middleware is outside it
            fast = fast.app
        behind = fast.app
        handed: list[str] = []

        async def counting(scope: Any, receive: Any, send: Any) -> None:
            handed.append(scope["path"])
            await behind(scope, receive, send)

        fast.app = counting
        for k in range(3):
            raw = b'{"t": %d, "observations": [[0.5, 0.25]]}' % k
            assert made.run(_call(app, f"/v1/sessions/{sid}/steps", JSON, [raw]))[0] == 200
        items = json.dumps({"items": [{"session_id": sid, "t": 3, "observation": [1, 2]}]})
        assert made.run(_call(app, "/v1/steps", JSON, [items.encode()]))[0] == 200
        assert handed == []
        refused = b'{"t": true, "observations": [[0.5, 0.25]]}'
        assert made.run(_call(app, f"/v1/sessions/{sid}/steps", JSON, [refused]))[0] == 422
        assert handed == [f"/v1/sessions/{sid}/steps"]
    finally:
        made.close()


def _items(pair: Pair, sessions: list[str], row: list[float]) -> list[dict[str, Any]]:
    return [{"session_id": s, "t": pair.t(s), "observation": row} for s in sessions]


def test_vectors_of_many_environments_match(pair: Pair, models_dir: Path) -> None:
    """Vectors of up to 100 environments (single models, ensembles, recorded sessions among
    them), clean, with errors in the middle of the batch, sent again as retries, and one over
    SPECTATOR_LARGE_BODY_BYTES (the route's path), answer the same bytes on both paths."""
    settings = pair.apps[0].state.spectator.settings  # the pair's store, memory or Redis
    made = Pair(
        models_dir,
        settings.session_store,
        tokens=False,
        prefix=f"{settings.redis_prefix}many:",
        overrides={
            "max_body_bytes": 1 << 20,
            "large_body_bytes": 6000,
            "max_items_per_request": 256,
        },
        per_model=20,
    )
    try:
        single, ensemble = made.by_model[MODELS[0]], made.by_model[MODELS[1]]
        rng = np.random.default_rng(5)
        for _ in range(3):  # clean vectors: each of the one pass's kinds
            for sessions in (single[:64], ensemble, single[:100]):
                row = rng.normal(size=2).astype(np.float32).tolist()
                raw = json.dumps({"items": _items(made, sessions, row)}).encode()
                status, _, body = made.both("/v1/steps", JSON, [raw])
                assert status == 200 and body.endswith(b'"errors":0}'), body[-200:]
        again = raw
        assert made.both("/v1/steps", JSON, [again])[0] == 200  # every item a retry
        defects = [
            {"session_id": "unknown-session-0001", "t": 0, "observation": [0.5, 0.5]},
            {"session_id": "bad!id", "t": 0, "observation": [0.5, 0.5]},
            {"session_id": single[3], "t": made.t(single[3]) + 5, "observation": [0.5, 0.5]},
            {"session_id": single[4], "t": made.t(single[4]), "observation": [0.5]},
            {"session_id": single[5], "t": made.t(single[5]), "observation": [1e39, 0.5]},
            {"session_id": single[6], "t": made.t(single[6]), "observation": [3e38, -3e38]},
        ]
        for k, defect in enumerate([*defects, None]):
            items = _items(made, single[10:50], [0.25, -0.5])
            if defect is not None:
                items.insert(3 + 5 * k, defect)
            else:  # no error: two models in one vector, and a session twice
                items.insert(20, _items(made, ensemble[:1], [0.5, 0.5])[0])
                items.append({**items[7], "t": items[7]["t"] + 1})
            raw = json.dumps({"items": items}).encode()
            status, _, body = made.both("/v1/steps", JSON, [raw])
            assert status == 200 and body.endswith(b'"errors":0}') == (defect is None)
        _same_end(made)
    finally:
        made.close()
