"""Hardening, round 2: input the service must refuse cleanly or treat as what it means.

- a model version written in non-ASCII digits (``key-csc@²``, ``@①``, ``@٢``, ``@２``) is a 422
  ``invalid-model-name`` on every route that takes a model reference, never a 500 (which
  also reset the keep-alive connection) and never read as version 2;
- −0.0 and 0.0 are the same value for a retried step, label and episode;
- a compressed request body (any ``Content-Encoding`` but identity) is a 415;
- HEAD is answered on every GET route, like GET without a body.
"""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from service_helpers import AppFactory

from spectator.client.api_calls import split_ref
from spectator.service import Settings, create_app
from spectator.service.problem import PROBLEMS
from spectator.service.served_model import parse_model_ref

JSON = {"content-type": "application/json"}
#: superscripts, a circled digit, Arabic-Indic and fullwidth two, a Devanagari one, ...
UNICODE_DIGITS = ("²", "¹", "³", "①", "٢", "２", "१", "1²", "𝟐", "⁰")


def _problem(r: httpx.Response, status: int, slug: str) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = r.json()
    assert body["type"] == f"urn:spectator:problem:{slug}"
    assert body["status"] == status and body["title"] == PROBLEMS[slug][1]
    return body


# -- defect 1: unicode digits in a version ---------------------------------------------------
@pytest.mark.parametrize("digits", UNICODE_DIGITS)
def test_parse_model_ref_takes_ascii_digits_only(digits: str) -> None:
    from spectator.service.problem import ProblemError

    with pytest.raises(ProblemError) as caught:
        parse_model_ref(f"key-csc@{digits}")
    assert caught.value.status == 422 and caught.value.slug == "invalid-model-name"
    assert parse_model_ref("key-csc@12") == ("key-csc", 12)


@pytest.mark.parametrize("digits", UNICODE_DIGITS)
def test_the_client_takes_ascii_digits_only(digits: str) -> None:
    with pytest.raises(ValueError, match="positive integer"):
        split_ref(f"key-csc@{digits}")
    assert split_ref("key-csc@3") == ("key-csc", 3)


@pytest.mark.parametrize("digits", ["²", "①", "٢", "２"])
def test_a_unicode_digit_version_is_a_422_on_every_route_and_the_connection_lives(
    make_client: AppFactory, tmp_path: Path, digits: str
) -> None:
    client: TestClient = make_client(label_store=f"sqlite:///{tmp_path / 'labels.sqlite'}")
    ref = f"key-csc@{digits}"
    calls = [
        ("POST", "/v1/sessions", {"model": ref}),
        ("POST", "/v1/rewards", {"model": ref, "trajectories": [[[0.1, 0.2]]]}),
        ("POST", "/v1/labels", {"model": ref, "observations": [[0.1, 0.2]], "return": 1.0}),
        ("GET", f"/v1/models/{ref}", None),
    ]
    for method, path, body in calls:
        r = client.request(method, path, json=body)
        detail = _problem(r, 422, "invalid-model-name")["detail"]
        assert "positive integer" in detail, (path, detail)
        # The next request on the same client is answered as usual.
        assert client.get("/healthz").status_code == 200


# -- defect 6a: −0.0 and 0.0 -----------------------------------------------------------------
def test_a_retried_step_with_0_where_the_original_sent_minus_0_is_a_replay(
    client: TestClient,
) -> None:
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    first = client.post(
        f"/v1/sessions/{sid}/steps", content=b'{"t":0,"observations":[[-0.0,0.5]]}', headers=JSON
    )
    assert first.status_code == 200, first.text
    retry = client.post(
        f"/v1/sessions/{sid}/steps", content=b'{"t":0,"observations":[[0.0,0.5]]}', headers=JSON
    )
    assert retry.status_code == 200, retry.text
    assert retry.json() == first.json()
    # ... and the other way round, on the vector route.
    sid2 = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    items = b'{"items":[{"session_id":"%s","t":0,"observation":[%s,0.5]}]}'
    a = client.post("/v1/steps", content=items % (sid2.encode(), b"0"), headers=JSON)
    b = client.post("/v1/steps", content=items % (sid2.encode(), b"-0.0"), headers=JSON)
    assert a.status_code == b.status_code == 200, (a.text, b.text)
    assert a.json() == b.json()


def test_a_retried_label_with_0_where_the_original_sent_minus_0_is_a_duplicate(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client: TestClient = make_client(label_store=f"sqlite:///{tmp_path / 'labels.sqlite'}")
    first = client.post(
        "/v1/labels",
        content=b'{"model":"key-csc","observations":[[-0.0,0.2]],"return":-0.0,"episode_id":"e"}',
        headers=JSON,
    )
    assert first.status_code == 201, first.text
    retry = client.post(
        "/v1/labels",
        content=b'{"model":"key-csc","observations":[[0.0,0.2]],"return":0.0,"episode_id":"e"}',
        headers=JSON,
    )
    assert retry.status_code == 200, retry.text
    assert retry.json()["duplicate"] is True


def test_a_retried_episode_with_0_where_the_original_sent_minus_0_is_a_duplicate(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client: TestClient = make_client(label_store=f"sqlite:///{tmp_path / 'labels.sqlite'}")
    spec = {"name": "zeros", "obs_dim": 2}
    assert client.post("/v1/tasks", json=spec).status_code in (200, 201)
    body = b'{"task":"zeros","observations":[[%s,1.0]],"episode_id":"ep"}'
    first = client.post("/v1/episodes", content=body % b"-0.0", headers=JSON)
    assert first.status_code == 201, first.text
    retry = client.post("/v1/episodes", content=body % b"0.0", headers=JSON)
    assert retry.status_code == 200, retry.text


# -- defect 6b: compressed bodies ------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["gzip", "deflate", "br", "GZIP", "gzip, identity"])
def test_a_compressed_body_is_a_415_that_says_so(client: TestClient, encoding: str) -> None:
    raw = gzip.compress(b'{"model":"key-csc"}')
    r = client.post("/v1/sessions", content=raw, headers={**JSON, "content-encoding": encoding})
    body = _problem(r, 415, "unsupported-media-type")
    assert "Content-Encoding" in body["detail"] and "compressed" in body["detail"]
    assert r.headers["accept-encoding"] == "identity"


def test_identity_content_encoding_is_accepted(client: TestClient) -> None:
    r = client.post(
        "/v1/sessions",
        content=b'{"model":"key-csc"}',
        headers={**JSON, "content-encoding": "identity"},
    )
    assert r.status_code == 201, r.text


# -- defect 6c: HEAD -------------------------------------------------------------------------
def test_head_is_answered_like_get_without_a_body(client: TestClient) -> None:
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    for path in (
        "/healthz",
        "/readyz",
        "/metrics",
        "/v1/models",
        "/v1/models/key-csc",
        f"/v1/sessions/{sid}",
    ):
        get = client.get(path)
        head = client.head(path)
        assert head.status_code == get.status_code == 200, (path, head.text)
        assert head.content == b"", path
        assert head.headers["content-type"] == get.headers["content-type"], path
    # An unknown session is the GET's 404, without its body.
    head = client.head("/v1/sessions/nope")
    assert head.status_code == 404 and head.content == b""
    # Metrics name HEAD as HEAD, by its route template.
    assert (
        'method="HEAD",route="/v1/sessions/{session_id}",status="404"'
        in client.get("/metrics").text
    )


def test_head_on_a_post_only_route_is_405_and_allow_names_head_beside_get(
    client: TestClient,
) -> None:
    r = client.head("/v1/rewards")
    assert r.status_code == 405 and r.content == b""
    assert r.headers["allow"] == "POST"
    r = client.post("/v1/models")
    assert r.status_code == 405
    assert r.headers["allow"] == "GET, HEAD"


def test_head_leaves_the_openapi_document_as_it_was() -> None:
    document = create_app(Settings(models_dir=Path("/nonexistent"))).openapi()
    for item in document["paths"].values():
        assert "head" not in item


# -- a 500 says the connection closes ------------------------------------------------------
def test_an_unexpected_error_is_a_500_that_says_the_connection_closes() -> None:
    # uvicorn closes the connection after a 500 (Starlette re-raises the exception); without
    # Connection: close a client reused it, and its next request failed with a reset.
    app = create_app(Settings(models_dir=Path("/nonexistent"), poll_interval_s=0))

    @app.get("/boom")
    async def boom() -> None:
        raise RuntimeError("a bug")

    with TestClient(app, raise_server_exceptions=False) as client:
        r = client.get("/boom")
        _problem(r, 500, "internal-error")
        assert r.headers["connection"] == "close"
