"""Schemathesis against the app's own OpenAPI document: every operation, valid and invalid
input, no 5xx and every response as the document says (status, content type, schema).

Each operation is one test; its cases go through Starlette's TestClient to the real app,
serving the tiny checkpoints of ``conftest.py``. Random strings are almost never a model
or session this server knows, so half the cases have their model replaced by a served
one, their observations cut to its length (2) and their session id by a live session's:
that is what carries the fuzzer's extreme numbers into the model maths and the session
rules, where a bug would hide.

Bounded for CI (``SPECTATOR_FUZZ_EXAMPLES`` cases per operation, 40 by default); the long
run is ``scripts/fuzz_long.sh``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import hypothesis.strategies as st
import orjson
import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import positive_data_acceptance

from spectator.service import Settings, create_app

pytestmark = pytest.mark.slow

EXAMPLES = int(os.environ.get("SPECTATOR_FUZZ_EXAMPLES", "40"))
MODELS = ("key-csc", "toggle-emb", "toggle-isnn", "key-csc@1")
OBS_DIM = 2  # every checkpoint of conftest.py observes two numbers

# The document does not depend on the checkpoints: a bare app gives it.
schema = schemathesis.openapi.from_dict(
    create_app(Settings(models_dir=Path("/nonexistent"), poll_interval_s=0)).openapi()
)
schema.config.generation.update(
    modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
    max_examples=EXAMPLES,
    database="none",
)


def _fit(rows: Any) -> Any:
    if not isinstance(rows, list):
        return rows
    return [
        (row[:OBS_DIM] + [0.5] * (OBS_DIM - len(row)))
        if isinstance(row, list) and all(type(v) in (int, float) for v in row)
        else row
        for row in rows
    ]


def _served(body: dict[str, Any], model: str | None = None) -> dict[str, Any]:
    """``body`` on a served model (if it names one) with observations of its length."""
    out = dict(body) if model is None else dict(body, model=model)
    if "observations" in out:
        out["observations"] = _fit(out["observations"])
    if isinstance(out.get("trajectories"), list):
        out["trajectories"] = [_fit(t) for t in out["trajectories"]]
    if isinstance(out.get("items"), list):
        out["items"] = [
            dict(i, observation=_fit([i["observation"]])[0])
            if isinstance(i, dict) and isinstance(i.get("observation"), list)
            else i
            for i in out["items"]
        ]
    return out


@schema.hook
def flatmap_body(context: Any, body: Any) -> st.SearchStrategy[Any]:
    if not isinstance(body, dict):
        return st.just(body)
    if isinstance(body.get("model"), str):  # not where a negative case broke the type
        return st.one_of(st.just(body), st.sampled_from(MODELS).map(lambda m: _served(body, m)))
    if "model" not in body and ("observations" in body or "items" in body):
        return st.one_of(st.just(body), st.just(_served(body)))
    return st.just(body)


LIVE = "live-session"  # replaced by a session the app holds, at send time


@schema.hook
def flatmap_path_parameters(context: Any, params: dict[str, Any] | None) -> st.SearchStrategy[Any]:
    if not params:
        return st.just(params)
    if "session_id" in params:
        return st.one_of(st.just(params), st.just(dict(params, session_id=LIVE)))
    if "ref" in params:
        return st.one_of(st.just(params), st.sampled_from(MODELS).map(lambda m: {"ref": m}))
    return st.just(params)


@pytest.fixture(scope="module")
def fuzz_client(
    checkpoint_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    labels = tmp_path_factory.mktemp("fuzz-labels") / "labels.sqlite"
    app = create_app(
        Settings(models_dir=checkpoint_dir, poll_interval_s=0, label_store=f"sqlite:///{labels}")
    )
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _send(client: TestClient, case: Any) -> Any:
    kwargs = case.as_transport_kwargs(base_url="http://testserver")
    if LIVE in kwargs["url"]:
        created = client.post("/v1/sessions", json={"model": "key-csc", "record": True})
        kwargs["url"] = kwargs["url"].replace(LIVE, created.json()["session_id"])
    body = {"json": kwargs["json"]} if "json" in kwargs else {"content": kwargs.get("data")}
    return client.request(
        kwargs["method"],
        kwargs["url"],
        params=kwargs.get("params"),
        headers=kwargs.get("headers"),
        **body,
    )


@schema.parametrize()
@settings(deadline=None, suppress_health_check=list(HealthCheck))
def test_every_operation_answers_as_documented_and_never_5xx(
    case: Any, fuzz_client: TestClient
) -> None:
    response = _send(fuzz_client, case)
    # A random model name or session id is a 404, not a rejection of valid input.
    case.validate_response(response, excluded_checks=[positive_data_acceptance])


# -- non-ASCII text in every name and id -----------------------------------------------------
# Found by hand (hardening round 2): str.isdigit() took '²' as a digit, int() did not, and
# `key-csc@²` was a 500 on four routes (and '٢' read as version 2). Every model name,
# version, session id, episode id and task name, in a path, a query or a body, gets text
# of any script here: digits of every kind ('²', '①', '٢', '２', 'Ⅻ'), letters, marks,
# controls, around and inside names the server serves.
_DIGITS = st.characters(categories=("Nd", "No", "Nl"))
_TEXT = st.text(st.characters(exclude_categories=("Cs",)), max_size=24)
_UNICODE = st.one_of(
    _TEXT,
    st.text(_DIGITS, min_size=1, max_size=6),
    st.text(st.characters(min_codepoint=0x80, exclude_categories=("Cs",)), min_size=1),
)
_VERSION = st.one_of(
    st.sampled_from(["²", "¹", "³", "①", "٢", "２", "१", "𝟐", "Ⅻ", "1²", "٢٢"]),
    st.text(st.characters(categories=("No",)), min_size=1, max_size=3),  # isdigit(), no int()
    st.text(_DIGITS, min_size=1, max_size=4),
    st.tuples(st.sampled_from(["", "1", "2", "01"]), st.text(_DIGITS, min_size=1, max_size=2)).map(
        "".join
    ),
    _UNICODE,
)
_NAME = st.one_of(
    _UNICODE,
    st.tuples(st.sampled_from(["key-csc", "toggle-emb", "key", "toggle", "cart"]), _UNICODE).map(
        "".join
    ),
    st.tuples(_UNICODE, st.sampled_from(["-csc", "-emb", ""])).map("".join),
)
_REF = st.one_of(
    _NAME,
    st.tuples(st.sampled_from(["key-csc", "toggle-emb"]) | _NAME, _VERSION).map("@".join),
)
_ID = st.one_of(_UNICODE, st.tuples(st.sampled_from(["ep-", "e", LIVE]), _UNICODE).map("".join))
_OBS = [[0.1, 0.2], [0.3, 0.4]]


def _path(text: str) -> str:
    return quote(text, safe="@")


def _unicode_calls() -> st.SearchStrategy[tuple[str, str, Any]]:
    """(method, url, JSON body or None), each with non-ASCII text in a name or an id."""
    label = st.fixed_dictionaries(
        {"model": _REF, "observations": st.just(_OBS), "return": st.just(1.0)},
        optional={"episode_id": _ID, "source": _UNICODE, "version": st.integers(1, 3)},
    )
    task_label = st.fixed_dictionaries(
        {"task": _NAME, "observations": st.just(_OBS), "return": st.just(1.0)},
        optional={"episode_id": _ID, "source": _UNICODE},
    )
    episode_label = st.fixed_dictionaries({"episode_id": _ID, "return": st.just(1.0)})
    episode = st.fixed_dictionaries(
        {"task": _NAME, "observations": st.just(_OBS)},
        optional={"episode_id": _ID, "source": _UNICODE},
    )
    preference = st.fixed_dictionaries(
        {
            "task": _NAME,
            "a": _ID | st.just(_OBS),
            "b": _ID | st.just(_OBS),
            "preferred": st.sampled_from(["a", "b", "tie"]),
        },
        optional={"preference_id": _ID, "source": _UNICODE},
    )
    rating = st.fixed_dictionaries(
        {"task": _NAME, "rating": _UNICODE | st.integers(-2, 5)},
        optional={"episode_id": _ID, "observations": st.just(_OBS), "source": _UNICODE},
    )
    task = st.fixed_dictionaries(
        {"name": _NAME, "obs_dim": st.just(2)},
        optional={"obs_names": st.lists(_UNICODE, max_size=2), "description": _UNICODE},
    )
    return st.one_of(
        st.builds(lambda r: ("POST", "/v1/sessions", {"model": r}), _REF),
        st.builds(lambda r: ("POST", "/v1/sessions", {"model": r, "version": 1}), _REF),
        st.builds(lambda r: ("POST", "/v1/rewards", {"model": r, "trajectories": [_OBS]}), _REF),
        st.builds(lambda r: ("GET", f"/v1/models/{_path(r)}", None), _REF),
        st.builds(lambda b: ("POST", "/v1/labels", b), label | task_label | episode_label),
        st.builds(lambda b: ("POST", "/v1/labels", {"labels": [b]}), label | task_label),
        st.builds(lambda r: ("GET", f"/v1/labels/stats?model={quote(r, safe='')}", None), _REF),
        st.builds(lambda i: ("GET", f"/v1/labels/{_path(i)}", None), _ID),
        st.builds(lambda i: ("GET", f"/v1/sessions/{_path(i)}", None), _ID),
        st.builds(lambda i: ("DELETE", f"/v1/sessions/{_path(i)}", None), _ID),
        st.builds(
            lambda i: ("POST", f"/v1/sessions/{_path(i)}/steps", {"t": 0, "observations": _OBS}),
            _ID,
        ),
        st.builds(
            lambda i, e: ("POST", f"/v1/sessions/{_path(i)}/label", {"return": 1, "episode_id": e}),
            _ID,
            _ID,
        ),
        st.builds(
            lambda i: (
                "POST",
                "/v1/steps",
                {"items": [{"session_id": i, "t": 0, "observation": [0, 1]}]},
            ),
            _ID,
        ),
        st.builds(lambda b: ("POST", "/v1/tasks", b), task),
        st.builds(lambda n: ("GET", f"/v1/tasks/{_path(n)}", None), _NAME),
        st.builds(lambda b: ("POST", "/v1/episodes", b), episode),
        st.builds(lambda b: ("POST", "/v1/episodes", {"episodes": [b]}), episode),
        st.builds(lambda b: ("POST", "/v1/preferences", b), preference),
        st.builds(lambda b: ("POST", "/v1/preferences", {"preferences": [b]}), preference),
        st.builds(lambda b: ("POST", "/v1/ratings", b), rating),
        st.builds(lambda b: ("POST", "/v1/ratings", {"ratings": [b]}), rating),
        st.builds(
            lambda n, s: ("PUT", f"/v1/tasks/{_path(n)}/scale", {"scale": [s, "x"]}),
            _NAME,
            _UNICODE,
        ),
    )


@given(call=_unicode_calls())
@settings(
    max_examples=EXAMPLES * 10,
    deadline=None,
    database=None,
    suppress_health_check=list(HealthCheck),
)
def test_unicode_in_every_name_and_id_is_never_5xx(
    call: tuple[str, str, Any], fuzz_client: TestClient
) -> None:
    deadline = time.monotonic() + 30
    while fuzz_client.get("/readyz").status_code != 200:  # models-loading is a fair 503
        assert time.monotonic() < deadline, "models not loaded"
        time.sleep(0.01)
    method, url, body = call
    if LIVE in url or (body is not None and LIVE in str(body)):
        created = fuzz_client.post("/v1/sessions", json={"model": "key-csc", "record": True})
        sid = created.json()["session_id"]
        url = url.replace(LIVE, sid)
        if body is not None:
            body = orjson.loads(orjson.dumps(body).replace(LIVE.encode(), sid.encode()))
    response = fuzz_client.request(method, url, json=body)
    assert response.status_code < 500, (method, url, body, response.text)
    if response.status_code >= 400:
        assert response.headers["content-type"] == "application/problem+json", response.text


def test_every_error_is_documented_as_problem_json() -> None:
    # Found by fuzzing: errors were documented as application/json (FastAPI's
    # HTTPValidationError for 422), and 400, 413, 415 not at all.
    document = create_app(Settings(models_dir=Path("/nonexistent"))).openapi()
    assert "HTTPValidationError" not in document["components"]["schemas"]
    for path, item in document["paths"].items():
        for method, operation in item.items():
            responses = operation["responses"]
            for status, response in responses.items():
                if status[0] in "45":
                    assert list(response["content"]) == ["application/problem+json"], (path, status)
            if "requestBody" in operation:
                assert {"400", "413", "415", "422"} <= set(responses), (method, path)
    # Found by the long run: a repeated label answers 200 (duplicate: true), undocumented.
    for path in ("/v1/labels", "/v1/sessions/{session_id}/label"):
        assert {"200", "201"} <= set(document["paths"][path]["post"]["responses"]), path
    created = document["paths"]["/v1/sessions"]["post"]["responses"]["201"]
    assert {"StepSession", "GetSession", "CloseSession"} <= set(created["links"])
