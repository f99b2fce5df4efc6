"""Every error case of the issue: its status and an application/problem+json body."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from service_helpers import AppFactory, FakeClock

from spectator.service.problem import PROBLEMS

JSON = {"content-type": "application/json"}


def assert_problem(r, status: int, slug: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    body = r.json()
    assert body["type"] == f"urn:spectator:problem:{slug}"
    assert body["status"] == status and body["title"] == PROBLEMS[slug][1]
    assert len(body["detail"]) > 20
    return body


def _session(client: TestClient, model: str = "key-csc") -> str:
    return client.post("/v1/sessions", json={"model": model}).json()["session_id"]


def _steps(client: TestClient, sid: str, body: bytes):
    return client.post(f"/v1/sessions/{sid}/steps", content=body, headers=JSON)


def test_wrong_observation_length_names_the_row_and_what_the_model_observes(
    client: TestClient,
) -> None:
    sid = _session(client)
    body = assert_problem(
        _steps(client, sid, b'{"t":0,"observations":[[1,2],[1,2,3]]}'), 422, "observation-length"
    )
    assert "observations[1]" in body["detail"] and "[x, y]" in body["detail"]
    assert body["expected"] == 2 and body["got"] == 3
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == 0  # nothing advanced


@pytest.mark.parametrize("value", [b"NaN", b"Infinity", b"-Infinity", b"1e39", b"1e999"])
def test_nan_and_inf_are_422(client: TestClient, value: bytes) -> None:
    sid = _session(client)
    body = assert_problem(
        _steps(client, sid, b'{"t":0,"observations":[[0.5,' + value + b"]]}"),
        422,
        "observation-not-finite",
    )
    assert body["at"] == [0, 1] and "(y)" in body["detail"]


def test_nan_in_scoring_and_vector_items_is_422(client: TestClient) -> None:
    r = client.post(
        "/v1/rewards",
        content=b'{"model":"key-csc","trajectories":[[[0,0]],[[0,NaN]]]}',
        headers=JSON,
    )
    assert "trajectories[1][0]" in assert_problem(r, 422, "observation-not-finite")["detail"]
    sid = _session(client)
    r = client.post(
        "/v1/steps",
        content=b'{"items":[{"session_id":"' + sid.encode() + b'","t":0,"observation":[NaN,1]}]}',
        headers=JSON,
    )
    assert r.status_code == 200
    item = r.json()["items"][0]
    assert item["error"]["type"].endswith("observation-not-finite")
    assert "items[0].observation" in item["error"]["detail"]


def test_too_many_steps_items_and_trajectories_are_422(make_client: AppFactory) -> None:
    client = make_client(max_steps_per_request=4, max_items_per_request=3, max_trajectories=2)
    sid = _session(client)
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]] * 5})
    assert assert_problem(r, 422, "too-many-steps")["limit"] == 4
    items = [{"session_id": sid, "t": 0, "observation": [0, 0]}] * 4
    assert (
        assert_problem(client.post("/v1/steps", json={"items": items}), 422, "too-many-items")[
            "limit"
        ]
        == 3
    )
    r = client.post("/v1/rewards", json={"model": "key-csc", "trajectories": [[[0, 0]]] * 3})
    assert_problem(r, 422, "too-many-trajectories")
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": []})
    assert_problem(r, 422, "invalid-request")


def test_body_over_the_limit_is_413_declared_or_streamed(make_client: AppFactory) -> None:
    client = make_client(max_body_bytes=4096)
    sid = _session(client)
    big = b'{"t":0,"observations":[' + b",".join([b"[0.5,0.5]"] * 1000) + b"]}"
    body = assert_problem(_steps(client, sid, big), 413, "body-too-large")
    assert body["limit"] == 4096

    def chunks():
        for _ in range(10):
            yield b" " * 1000

    r = client.post("/v1/rewards", content=chunks(), headers=JSON)
    assert_problem(r, 413, "body-too-large")
    assert _steps(client, sid, b'{"t":0,"observations":[[0.5,0.5]]}').status_code == 200


def test_unknown_model_version_and_session_are_404(client: TestClient) -> None:
    body = assert_problem(
        client.post("/v1/sessions", json={"model": "nope-csc"}), 404, "model-not-found"
    )
    assert "key-csc" in body["detail"]  # lists what is served
    body = assert_problem(
        client.post("/v1/sessions", json={"model": "key-csc@7"}), 404, "model-version-not-found"
    )
    assert body["versions"] == [1]
    assert_problem(client.get("/v1/models/nope-ins"), 404, "model-not-found")
    assert_problem(
        client.post("/v1/rewards", json={"model": "nope-ins", "trajectories": []}),
        404,
        "model-not-found",
    )
    for method, path in [
        ("post", "/v1/sessions/abcdefghijklmnop/steps"),
        ("get", "/v1/sessions/abcdefghijklmnop"),
        ("delete", "/v1/sessions/abcdefghijklmnop"),
        ("get", "/v1/sessions/bad%20id"),
    ]:
        kwargs = {"json": {"t": 0, "observations": [[0, 0]]}} if method == "post" else {}
        assert_problem(getattr(client, method)(path, **kwargs), 404, "session-not-found")
    assert_problem(client.get("/v2/nothing"), 404, "not-found")
    assert_problem(client.put("/v1/sessions"), 405, "method-not-allowed")


@pytest.mark.parametrize(
    "name",
    ["../../etc/passwd", "KEY-CSC", "key-lstm", "key csc", "key-csc@0", "key-csc@x", "a" * 300],
)
def test_model_names_are_validated(client: TestClient, name: str) -> None:
    assert_problem(client.post("/v1/sessions", json={"model": name}), 422, "invalid-model-name")
    assert_problem(
        client.post("/v1/rewards", json={"model": name, "trajectories": []}),
        422,
        "invalid-model-name",
    )


def test_an_expired_session_is_410_and_says_replay(
    make_client: AppFactory, clock: FakeClock
) -> None:
    client = make_client(clock=clock, session_ttl_s=60)
    sid = _session(client)
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]}
        ).status_code
        == 200
    )
    clock.advance(59)  # each request pushes expiry back
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"t": 1, "observations": [[0, 0]]}
        ).status_code
        == 200
    )
    clock.advance(61)
    body = assert_problem(
        client.post(f"/v1/sessions/{sid}/steps", json={"t": 2, "observations": [[0, 0]]}),
        410,
        "session-expired",
    )
    assert "replay" in body["detail"] and body["session_id"] == sid
    assert_problem(client.get(f"/v1/sessions/{sid}"), 410, "session-expired")
    item = client.post(
        "/v1/steps", json={"items": [{"session_id": sid, "t": 2, "observation": [0, 0]}]}
    )
    assert item.json()["items"][0]["error"]["status"] == 410


def test_the_session_limit_is_429_with_retry_after(
    make_client: AppFactory, clock: FakeClock
) -> None:
    client = make_client(clock=clock, max_sessions=3, session_ttl_s=100)
    sids = [_session(client) for _ in range(3)]
    clock.advance(30)
    r = client.post("/v1/sessions", json={"model": "key-csc"})
    body = assert_problem(r, 429, "session-limit")
    assert body["limit"] == 3
    assert r.headers["retry-after"] == "70"  # when the oldest idle session expires
    assert client.delete(f"/v1/sessions/{sids[0]}").status_code == 200
    assert client.post("/v1/sessions", json={"model": "key-csc"}).status_code == 201
    clock.advance(101)  # all idle: expired, so room again
    assert client.post("/v1/sessions", json={"model": "key-csc"}).status_code == 201


@pytest.mark.parametrize(
    ("body", "status", "slug"),
    [
        (b'{"t":0,', 400, "malformed-json"),
        (b"[]", 422, "invalid-request"),
        (b'{"t":"zero","observations":[[0,0]]}', 422, "invalid-request"),
        (b'{"t":-1,"observations":[[0,0]]}', 422, "invalid-request"),
        (b'{"t":0,"observations":[[0,0]],"extra":1}', 422, "invalid-request"),
        (b'{"t":0,"observations":[["a",0]]}', 422, "invalid-request"),
        (b'{"t":0,"observations":[0,0]}', 422, "invalid-request"),
        (b'{"t":1e400,"observations":[[0,0]]}', 422, "invalid-request"),
        # JSON types as the schema says (found by fuzzing: lax parsing took these):
        (b'{"t":0,"observations":[[true,false]]}', 422, "invalid-request"),
        (b'{"t":0,"observations":[["0.5","0.5"]]}', 422, "invalid-request"),
        (b'{"t":"0","observations":[[0,0]]}', 422, "invalid-request"),
    ],
)
def test_schema_errors_are_problems_never_500(
    client: TestClient, body: bytes, status: int, slug: str
) -> None:
    sid = _session(client)
    problem = assert_problem(_steps(client, sid, body), status, slug)
    if slug == "invalid-request":
        assert problem["errors"] and {"loc", "msg"} <= set(problem["errors"][0])


def test_a_create_body_of_other_json_types_is_422(client: TestClient) -> None:
    for record in (b"0", b'"true"', b"null"):
        r = client.post(
            "/v1/sessions", content=b'{"model":"key-csc","record":' + record + b"}", headers=JSON
        )
        assert_problem(r, 422, "invalid-request")


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
@pytest.mark.parametrize(("model", "value"), [("key-csc", 3.4e38), ("toggle-isnn", 3.4e38)])
def test_observations_the_model_cannot_score_are_422_and_nothing_advances(
    client: TestClient, model: str, value: float
) -> None:
    # Finite in float32, but the maths overflows to inf or NaN, which JSON would carry as
    # null (found by fuzzing). Every path refuses it, and the session stays usable.
    huge = [[0.5, 0.5], [value, value]]
    sid = _session(client, model)
    body = assert_problem(
        client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": huge}),
        422,
        "observation-out-of-range",
    )
    assert "observations[1]" in body["detail"]
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == 0
    other = _session(client, model)
    items = [
        {"session_id": sid, "t": 0, "observation": huge[1]},
        {"session_id": other, "t": 0, "observation": huge[0]},
    ]
    bad, fine = client.post("/v1/steps", json={"items": items}).json()["items"]
    assert bad["error"]["type"].endswith("observation-out-of-range")
    assert fine["t"] == 1 and fine["reward"] is not None  # items fail alone
    scored = client.post("/v1/rewards", json={"model": model, "trajectories": [[[0, 0]], huge]})
    assert "trajectories[1][1]" in assert_problem(scored, 422, "observation-out-of-range")["detail"]
    ok = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": huge[:1]})
    assert ok.status_code == 200 and None not in ok.json()["rewards"]


def test_a_405_allows_every_method_of_the_path(client: TestClient) -> None:
    # GET and DELETE /v1/sessions/{id} are two routes; Allow must name both (found by fuzzing).
    r = client.request("OPTIONS", "/v1/sessions/abcdefghijklmnop")
    assert_problem(r, 405, "method-not-allowed")
    assert {"GET", "DELETE"} <= set(r.headers["allow"].split(", "))


def test_a_body_that_is_not_json_is_415(client: TestClient) -> None:
    sid = _session(client)
    r = client.post(
        f"/v1/sessions/{sid}/steps", content=b"t=0", headers={"content-type": "text/plain"}
    )
    assert_problem(r, 415, "unsupported-media-type")


def test_a_session_that_keeps_moving_is_409_busy(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    sid = _session(client)
    store = client.app.state.spectator.store  # type: ignore[attr-defined]

    async def always_lose(*args: object, **kwargs: object) -> bool:
        return False  # as if another request advanced the session every time

    monkeypatch.setattr(store, "advance", always_lose)
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]})
    assert_problem(r, 409, "session-busy")
