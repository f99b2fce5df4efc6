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
