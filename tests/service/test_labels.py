"""Label intake against SQLite and the real PostgreSQL: idempotency by episode id, conflicts,
validation errors as problems, recorded sessions, stats, tokens, and an unreachable store.

PostgreSQL tests read ``SPECTATOR_POSTGRES_URL`` (default
postgresql://postgres@127.0.0.1:5432/test), work in a schema of their own (random name,
dropped afterwards) and skip when no server answers, unless ``SPECTATOR_REQUIRE_SERVICES=1``.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from service_helpers import AppFactory

from spectator.labelstore import content_digest, decode_observations, encode_observations
from spectator.service.labels.label_store import (
    LabelConflictError,
    LabelStore,
    LabelStoreUnavailableError,
    NewLabel,
)

TOKEN = "a-label-token-0123456789"


# -- stores ------------------------------------------------------------------------------------


@pytest.fixture
def store(label_url: str) -> Iterator[LabelStore]:
    s = LabelStore(label_url)
    yield s
    s.close()


def _label(episode_id: str = "ep-1", ret: float = 1.5, steps: int = 4, **kw: object) -> NewLabel:
    x = np.arange(steps * 2, dtype=np.float32).reshape(steps, 2) / 10
    model, source = str(kw.get("model", "key-csc")), str(kw.get("source", "api"))
    return NewLabel(
        episode_id=episode_id,
        model=model,
        model_version=1,
        source=source,
        ret=ret,
        steps=steps,
        obs_dim=2,
        observations=encode_observations(x),
        digest=content_digest(model, source, ret, x),
    )


def test_a_retried_label_is_stored_once_and_other_content_conflicts(store: LabelStore) -> None:
    first, created = store.add(_label())
    again, created_again = store.add(_label())
    assert created and not created_again
    assert again == first
    with pytest.raises(LabelConflictError) as info:
        store.add(_label(ret=2.0))
    assert info.value.existing.label_id == first.label_id
    assert store.stats() == [("key-csc", "api", 1, 4)]


def test_concurrent_submissions_of_one_episode_store_one_row(store: LabelStore) -> None:
    results: list[tuple[int, bool]] = []
    lock = threading.Lock()

    def submit() -> None:
        stored, created = store.add(_label("racing"))
        with lock:
            results.append((stored.label_id, created))

    threads = [threading.Thread(target=submit) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(created for _, created in results) == 1
    assert len({label_id for label_id, _ in results}) == 1
    assert store.stats() == [("key-csc", "api", 1, 4)]


def test_stats_count_per_model_and_source(store: LabelStore) -> None:
    for i in range(3):
        store.add(_label(f"a{i}", source="oracle"))
    store.add(_label("b0", source="rater", steps=2))
    store.add(_label("c0", model="toggle_switch-emb", steps=5))
    assert store.stats() == [
        ("key-csc", "oracle", 3, 12),
        ("key-csc", "rater", 1, 2),
        ("toggle_switch-emb", "api", 1, 5),
    ]
    assert store.stats("toggle_switch-emb") == [("toggle_switch-emb", "api", 1, 5)]


def test_sqlite_store_is_durable_wal_with_full_sync(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "labels.sqlite"
    s = LabelStore(f"sqlite:///{path}")
    s.add(_label())
    with s.engine.connect() as conn:
        raw = conn.connection.dbapi_connection
        assert raw is not None
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert raw.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    # A separate connection (another process would see the same) reads the committed row.
    with sqlite3.connect(path) as other:
        blob, steps, dim = other.execute(
            "SELECT observations, steps, obs_dim FROM spectator_labels"
        ).fetchone()
    np.testing.assert_array_equal(
        decode_observations(blob, steps, dim), np.arange(8, dtype=np.float32).reshape(4, 2) / 10
    )
    s.close()


def test_an_unreachable_store_is_unavailable_not_a_crash() -> None:
    s = LabelStore("postgresql://postgres@127.0.0.1:1/nothing")
    with pytest.raises(LabelStoreUnavailableError):
        s.add(_label())
    s.close()


# -- the API -----------------------------------------------------------------------------------
def _body(episode_id: str | None = "ep-1", ret: float = 2.5, **extra: object) -> dict:
    body: dict = {"model": "key-csc", "observations": [[0.1, 0.2], [0.3, 0.4]], "return": ret}
    if episode_id is not None:
        body["episode_id"] = episode_id
    return body | extra


def test_labels_round_trip_through_the_api(make_client: AppFactory, label_url: str) -> None:
    client = make_client(label_store=label_url)
    first = client.post("/v1/labels", json=_body(source="oracle"))
    assert first.status_code == 201, first.text
    stored = first.json()
    assert stored["duplicate"] is False and stored["steps"] == 2 and stored["version"] == 1
    assert first.headers["location"] == "/v1/labels/ep-1"
    again = client.post("/v1/labels", json=_body(source="oracle"))
    assert again.status_code == 200 and again.json() == stored | {"duplicate": True}
    assert client.get("/v1/labels/ep-1").json() == stored
    generated = client.post("/v1/labels", json=_body(episode_id=None))
    assert generated.status_code == 201 and len(generated.json()["episode_id"]) == 32
    stats = client.get("/v1/labels/stats").json()
    assert stats["total"] == 2 and stats["store"] in ("sqlite", "postgresql")
    assert stats["models"] == {
        "key-csc": {"labels": 2, "steps": 4, "sources": {"api": 1, "oracle": 1}}
    }
    assert client.get("/v1/labels/stats", params={"model": "toggle-csc"}).json()["total"] == 0


def test_the_same_episode_with_other_content_is_a_409(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    assert client.post("/v1/labels", json=_body()).status_code == 201
    for changed in (_body(ret=3.0), _body(source="rater"), _body(observations=[[0.1, 0.2]])):
        answer = client.post("/v1/labels", json=changed)
        assert answer.status_code == 409
        assert answer.headers["content-type"] == "application/problem+json"
        problem = answer.json()
        assert problem["type"].endswith(":label-conflict") and problem["episode_id"] == "ep-1"
        assert "new episode_id" in problem["detail"]
    assert client.get("/v1/labels/stats").json()["total"] == 1


@pytest.mark.parametrize(
    ("change", "status", "slug"),
    [
        ({"observations": [[0.1, 0.2], [0.3]]}, 422, "observation-length"),
        ({"observations": [[0.1, 0.2, 0.3]]}, 422, "observation-length"),
        ({"observations": [[0.1, 1e39]]}, 422, "observation-not-finite"),
        ({"observations": []}, 422, "invalid-request"),
        ({"observations": [[0.0, 0.0]] * 6}, 422, "label-too-long"),
        ({"return": "lots"}, 422, "invalid-request"),
        ({"episode_id": "has space"}, 422, "invalid-request"),
        ({"episode_id": "stats"}, 422, "invalid-request"),
        ({"source": ""}, 422, "invalid-request"),
        ({"colour": "red"}, 422, "invalid-request"),
        ({"model": "Key"}, 422, "invalid-model-name"),
        ({"model": "nope-csc"}, 404, "model-not-found"),
        ({"model": "key-csc@9"}, 404, "model-version-not-found"),
    ],
)
def test_bad_labels_are_problems_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, change: dict, status: int, slug: str
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", max_label_steps=5)
    answer = client.post("/v1/labels", json=_body() | change)
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"] == "application/problem+json"
    assert answer.json()["type"] == f"urn:spectator:problem:{slug}"
    assert client.get("/v1/labels/stats").json()["total"] == 0


def test_nan_literals_in_a_label_are_422(make_client: AppFactory, tmp_path: Path) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}")
    for raw, slug in [
        (b'{"model": "key-csc", "observations": [[0.1, NaN]], "return": 1}', "not-finite"),
        (b'{"model": "key-csc", "observations": [[0.1, 0.2]], "return": NaN}', "return-not"),
        (b'{"model": "key-csc", "observations": [[0.1, 0.2]], "return": -Infinity}', "return-not"),
        (b'{"model": "key-csc", "observations": [[0.1, 0.2]], "return": 1e400}', "return-not"),
    ]:
        answer = client.post(
            "/v1/labels", content=raw, headers={"content-type": "application/json"}
        )
        assert answer.status_code == 422 and slug in answer.json()["type"], answer.text


def test_recorded_sessions_are_labelled_once_within_the_bound(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url, max_label_steps=4)
    sid = client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()[
        "session_id"
    ]
    obs = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]
    assert client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": obs[:2]}
    ).is_success
    vector = {"items": [{"session_id": sid, "t": 2, "observation": obs[2]}]}
    assert client.post("/v1/steps", json=vector).json()["errors"] == 0
    first = client.post(f"/v1/sessions/{sid}/label", json={"return": 4.0, "source": "rater"})
    assert first.status_code == 201, first.text
    label = first.json()
    assert label["episode_id"] == f"session-{sid}" and label["steps"] == 3
    assert label["session_id"] == sid
    # Retries are recognised from the store, even once the session is gone.
    assert client.delete(f"/v1/sessions/{sid}").is_success
    again = client.post(f"/v1/sessions/{sid}/label", json={"return": 4.0, "source": "rater"})
    assert again.status_code == 200 and again.json()["duplicate"] is True
    changed = client.post(f"/v1/sessions/{sid}/label", json={"return": 5.0, "source": "rater"})
    assert changed.status_code == 409 and changed.json()["type"].endswith(":label-conflict")

    # The stored observations are the streamed ones, and their digest matches them.
    plain = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    client.post(f"/v1/sessions/{plain}/steps", json={"t": 0, "observations": obs})
    refused = client.post(f"/v1/sessions/{plain}/label", json={"return": 1.0})
    assert refused.status_code == 409 and refused.json()["type"].endswith(":session-not-recorded")
    long = client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()
    client.post(f"/v1/sessions/{long['session_id']}/steps", json={"t": 0, "observations": obs * 2})
    too_long = client.post(f"/v1/sessions/{long['session_id']}/label", json={"return": 1.0})
    assert too_long.status_code == 422 and too_long.json()["type"].endswith(":label-too-long")
    missing = client.post("/v1/sessions/no-such-session/label", json={"return": 1.0})
    assert missing.status_code == 404 and missing.json()["type"].endswith(":session-not-found")
    store = LabelStore(label_url)
    with store.engine.connect() as conn:
        row = conn.exec_driver_sql(
            "SELECT observations, steps, obs_dim, digest FROM spectator_labels"
        ).one()
    store.close()
    x = decode_observations(bytes(row[0]), row[1], row[2])
    np.testing.assert_array_equal(x, np.asarray(obs, np.float32))
    assert row[3] == content_digest("key-csc", "rater", 4.0, x)


def test_label_writes_need_a_token_when_tokens_are_set(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", api_tokens=TOKEN)
    refused = client.post("/v1/labels", json=_body())
    assert refused.status_code == 401 and refused.headers["www-authenticate"].startswith("Bearer")
    wrong = client.post("/v1/labels", json=_body(), headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401
    sid = client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()[
        "session_id"
    ]
    assert client.post(f"/v1/sessions/{sid}/label", json={"return": 1}).status_code == 401
    ok = client.post("/v1/labels", json=_body(), headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 201
    # Reads follow SPECTATOR_AUTH_SCOPE (admin: open).
    assert client.get("/v1/labels/stats").json()["total"] == 1


def test_a_down_label_store_answers_503_and_rewards_still_flow(make_client: AppFactory) -> None:
    client = make_client(label_store="postgresql://postgres@127.0.0.1:1/nothing")
    answer = client.post("/v1/labels", json=_body())
    assert answer.status_code == 503 and answer.headers["retry-after"] == "1"
    assert answer.json()["type"].endswith(":label-store-unavailable")
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    assert client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.1, 0.2]]}
    ).is_success
    assert client.get("/readyz").status_code == 200


# -- the task and episode forms, and batches ---------------------------------------------------
CART = {"name": "cart", "obs_dim": 4}
CART_OBS = [[0.0, 0.1, 0.2, 0.3], [0.4, 0.5, 0.6, 0.7]]


def _task_label(episode_id: str | None = "t-1", ret: float = 1.5, **extra: object) -> dict:
    body: dict = {"task": "cart", "observations": CART_OBS, "return": ret}
    if episode_id is not None:
        body["episode_id"] = episode_id
    return body | extra


def _task_labels(url: str, task: str) -> list[tuple[str, float, str]]:
    from spectator.labelstore import make_reader_engine, read_task_labels

    engine = make_reader_engine(url)
    try:
        return [(t.episode_id, t.return_value, t.source) for t in read_task_labels(engine, task)]
    finally:
        engine.dispose()


def test_task_form_labels_store_the_episode_and_its_return_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    assert client.post("/v1/tasks", json=CART).status_code == 201
    first = client.post("/v1/labels", json=_task_label(source="oracle"))
    assert first.status_code == 201, first.text
    stored = first.json()
    assert stored == {
        "episode_id": "t-1",
        "task": "cart",
        "return": 1.5,
        "source": "oracle",
        "steps": 2,
        "created_at": stored["created_at"],
        "duplicate": False,
    }
    again = client.post("/v1/labels", json=_task_label(source="oracle"))
    assert again.status_code == 200 and again.json() == stored | {"duplicate": True}
    other_return = client.post("/v1/labels", json=_task_label(ret=2.5, source="oracle"))
    assert other_return.status_code == 409
    assert other_return.json()["type"] == "urn:spectator:problem:label-conflict"
    other_obs = client.post("/v1/labels", json=_task_label(observations=CART_OBS[:1]))
    assert other_obs.status_code == 409
    assert other_obs.json()["type"] == "urn:spectator:problem:episode-conflict"
    generated = client.post("/v1/labels", json=_task_label(episode_id=None))
    assert generated.status_code == 201 and len(generated.json()["episode_id"]) == 32
    assert _task_labels(label_url, "cart") == [
        ("t-1", 1.5, "oracle"),
        (generated.json()["episode_id"], 1.5, "api"),
    ]
    task = client.get("/v1/tasks/cart").json()
    assert task["episodes"] == 2 and task["labels"] == {"return": 2, "preference": 0, "rating": 0}
    # The model form's stats are the model form's: nothing of the task form is in them.
    assert client.get("/v1/labels/stats").json()["total"] == 0
    metrics = client.get("/metrics").text
    assert 'spectator_returns_stored_total{source="oracle",task="cart"} 1.0' in metrics
    assert 'spectator_returns_stored_total{source="api",task="cart"} 1.0' in metrics


def test_an_unlabelled_episode_is_labelled_by_its_id(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    assert client.post("/v1/tasks", json=CART).status_code == 201
    missing = client.post("/v1/labels", json={"episode_id": "e-1", "return": 1.0})
    assert missing.status_code == 404
    assert missing.json()["type"] == "urn:spectator:problem:episode-not-found"
    assert missing.json()["episode_id"] == "e-1"
    episode = {"task": "cart", "observations": CART_OBS, "episode_id": "e-1"}
    assert client.post("/v1/episodes", json=episode).status_code == 201
    assert _task_labels(label_url, "cart") == []
    label = client.post("/v1/labels", json={"episode_id": "e-1", "return": -3.0})
    assert label.status_code == 201, label.text
    assert label.json()["steps"] == 2 and label.json()["task"] == "cart"
    # A task-form label of the stored episode, with the same return, is the same label.
    same = client.post("/v1/labels", json=_task_label("e-1", ret=-3.0))
    assert same.status_code == 200 and same.json()["duplicate"] is True
    assert _task_labels(label_url, "cart") == [("e-1", -3.0, "api")]


@pytest.mark.parametrize(
    ("body", "status", "slug"),
    [
        (_task_label(task="nope"), 404, "task-not-found"),
        (_task_label(observations=[[0.1, 0.2, 0.3]]), 422, "observation-length"),
        (_task_label(observations=[[0.1, 0.2, 0.3, 1e39]]), 422, "observation-not-finite"),
        (_task_label(observations=[]), 422, "invalid-request"),
        (_task_label(observations=[[0.0] * 4] * 6), 422, "label-too-long"),
        (_task_label(model="key-csc"), 422, "invalid-request"),
        ({"episode_id": "e-1", "return": "lots"}, 422, "invalid-request"),
        ({"episode_id": "e 1", "return": 1.0}, 422, "invalid-request"),
        ({"episode_id": "e-1", "return": 1.0, "colour": "red"}, 422, "invalid-request"),
        ({"return": 1.0}, 422, "invalid-request"),
        ({"labels": []}, 422, "invalid-request"),
        ({"labels": [1]}, 422, "invalid-request"),
    ],
)
def test_bad_task_and_episode_labels_are_problems_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, body: dict, status: int, slug: str
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = make_client(label_store=url, max_label_steps=5)
    assert client.post("/v1/tasks", json=CART).status_code == 201
    answer = client.post("/v1/labels", json=body)
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"] == "application/problem+json"
    assert answer.json()["type"] == f"urn:spectator:problem:{slug}"
    task = client.get("/v1/tasks/cart").json()
    assert task["episodes"] == 0 and task["labels"] == {"return": 0, "preference": 0, "rating": 0}


def test_non_finite_returns_of_the_new_forms_are_422(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}")
    assert client.post("/v1/tasks", json=CART).status_code == 201
    assert client.post(
        "/v1/episodes", json={"task": "cart", "observations": CART_OBS, "episode_id": "e-1"}
    ).is_success
    for raw in (
        b'{"task": "cart", "observations": [[0, 0, 0, 0]], "return": NaN}',
        b'{"task": "cart", "observations": [[0, 0, 0, 0]], "return": 1e400}',
        b'{"episode_id": "e-1", "return": -Infinity}',
    ):
        answer = client.post(
            "/v1/labels", content=raw, headers={"content-type": "application/json"}
        )
        assert answer.status_code == 422, answer.text
        assert answer.json()["type"].endswith(":return-not-finite")
    batch = b'{"labels": [{"episode_id": "e-1", "return": NaN}]}'
    answer = client.post("/v1/labels", content=batch, headers={"content-type": "application/json"})
    assert answer.json()["errors"] == 1
    assert answer.json()["items"][0]["type"].endswith(":return-not-finite")
    task = client.get("/v1/tasks/cart").json()
    assert task["episodes"] == 1 and task["labels"] == {"return": 0, "preference": 0, "rating": 0}


def test_the_task_form_names_both_feature_counts(make_client: AppFactory, tmp_path: Path) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}")
    assert client.post("/v1/tasks", json=CART).status_code == 201
    answer = client.post("/v1/labels", json=_task_label(observations=[[0.1, 0.2, 0.3]]))
    assert "task cart observes 4 features, got 3" in answer.json()["detail"]
    assert answer.json()["expected"] == 4 and answer.json()["got"] == 3


def test_a_label_batch_with_one_bad_item_stores_the_others_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    assert client.post("/v1/tasks", json=CART).status_code == 201
    assert (
        client.post(
            "/v1/episodes", json={"task": "cart", "observations": CART_OBS, "episode_id": "u-1"}
        ).status_code
        == 201
    )
    batch = {
        "labels": [
            _task_label("b-1"),
            _body("m-1"),  # the model form
            {"episode_id": "u-1", "return": 0.25},  # the episode form
            _task_label("b-2", observations=[[0.1, 0.2, 0.3]]),  # bad: 3 features
            {"episode_id": "nothing", "return": 1.0},  # no such episode
            _body("m-2", model="nope-csc"),  # no such model
        ]
    }
    answer = client.post("/v1/labels", json=batch)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["errors"] == 3
    items = body["items"]
    assert items[0]["episode_id"] == "b-1" and items[0]["task"] == "cart"
    assert items[0]["duplicate"] is False
    assert items[1]["episode_id"] == "m-1" and items[1]["model"] == "key-csc"
    assert items[1]["label_id"] >= 1 and items[1]["version"] == 1
    assert items[2] | {"created_at": "…"} == {
        "episode_id": "u-1",
        "task": "cart",
        "return": 0.25,
        "source": "api",
        "steps": 2,
        "created_at": "…",
        "duplicate": False,
    }
    assert items[3]["type"].endswith(":observation-length") and items[3]["status"] == 422
    assert items[4]["type"].endswith(":episode-not-found") and items[4]["status"] == 404
    assert items[5]["type"].endswith(":model-not-found") and items[5]["status"] == 404
    assert _task_labels(label_url, "cart") == [("b-1", 1.5, "api"), ("u-1", 0.25, "api")]
    assert client.get("/v1/labels/m-1").json() == items[1]

    retried = client.post("/v1/labels", json=batch).json()
    assert retried["errors"] == 3
    for i in (0, 1, 2):
        assert retried["items"][i] == items[i] | {"duplicate": True}
    assert _task_labels(label_url, "cart") == [("b-1", 1.5, "api"), ("u-1", 0.25, "api")]
    assert client.get("/v1/labels/stats").json()["total"] == 1
    assert client.get("/v1/tasks/cart").json()["labels"] == {
        "return": 2,
        "preference": 0,
        "rating": 0,
    }
    changed = client.post("/v1/labels", json={"labels": [_task_label("b-1", ret=9.0)]}).json()
    assert changed["errors"] == 1 and changed["items"][0]["type"].endswith(":label-conflict")
    model_conflict = client.post("/v1/labels", json={"labels": [_body("m-1", ret=9.0)]}).json()
    assert model_conflict["items"][0]["type"].endswith(":label-conflict")


def test_new_label_forms_need_a_token_when_tokens_are_set(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", api_tokens=TOKEN)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert client.post("/v1/tasks", json=CART, headers=auth).status_code == 201
    for body in (
        _task_label(),
        {"episode_id": "t-1", "return": 1.0},
        {"labels": [_task_label()]},
    ):
        assert client.post("/v1/labels", json=body).status_code == 401
    assert client.get("/v1/tasks/cart").json()["labels"] == {
        "return": 0,
        "preference": 0,
        "rating": 0,
    }
    assert client.post("/v1/labels", json=_task_label(), headers=auth).status_code == 201
