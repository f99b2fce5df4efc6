"""``POST /v1/episodes`` and the episodes recorded sessions become, against SQLite and the real
PostgreSQL: idempotency by episode id, conflicts, validation against the task, batches
(per-item answers, one bad item, duplicates inside a batch, a retried batch stored once),
recorded sessions stored on DELETE and on expiry (then labelled by episode id after they
are gone), tokens, and a label store that is down."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_helpers import AppFactory, FakeClock
from sqlalchemy import select

from spectator.labelstore import (
    EPISODES,
    decode_observations,
    encode_observations,
    episode_digest,
    make_reader_engine,
    read_task_labels,
)
from spectator.service.labels.episode_store import (
    AddEpisode,
    AddLabelledEpisode,
    EpisodeStore,
    NewEpisode,
    NewReturn,
    ReturnWritten,
)
from spectator.service.labels.label_store import LabelStore, LabelStoreUnavailableError

TOKEN = "an-episode-token-0123456789"
CART = {"name": "cart", "obs_dim": 4, "obs_names": ["x", "v", "angle", "omega"]}
OBS = [[0.0, 0.1, 0.02, 0.0], [0.01, 0.12, 0.02, -0.1], [0.02, 0.13, 0.01, -0.2]]


def _cart_client(make_client: AppFactory, url: str, **settings: Any) -> Any:
    client = make_client(label_store=url, **settings)
    headers = {"Authorization": f"Bearer {TOKEN}"} if "api_tokens" in settings else {}
    assert client.post("/v1/tasks", json=CART, headers=headers).status_code == 201
    return client


def _episode(episode_id: str | None = "ep-1", obs: list | None = None, **extra: Any) -> dict:
    body: dict = {"task": "cart", "observations": OBS if obs is None else obs}
    if episode_id is not None:
        body["episode_id"] = episode_id
    return body | extra


def _stored(url: str) -> list[Any]:
    """Every stored episode row, in insertion order (none before the database exists)."""
    store = LabelStore(url)
    try:
        store.ensure_schema()
        with store.engine.connect() as conn:
            return list(conn.execute(select(EPISODES).order_by(EPISODES.c.id)).all())
    finally:
        store.close()


def _episodes_of(client: Any, task: str) -> int:
    n: int = client.get(f"/v1/tasks/{task}").json()["episodes"]
    return n


# -- one episode ---------------------------------------------------------------------------
def test_an_episode_is_stored_once_and_other_content_conflicts(
    make_client: AppFactory, label_url: str
) -> None:
    client = _cart_client(make_client, label_url)
    first = client.post("/v1/episodes", json=_episode(source="ppo"))
    assert first.status_code == 201, first.text
    stored = first.json()
    assert stored == {
        "episode_id": "ep-1",
        "task": "cart",
        "steps": 3,
        "source": "ppo",
        "created_at": stored["created_at"],
        "duplicate": False,
    }
    assert stored["created_at"].endswith("Z")
    again = client.post("/v1/episodes", json=_episode(source="ppo"))
    assert again.status_code == 200 and again.json() == stored | {"duplicate": True}
    changed = client.post("/v1/episodes", json=_episode(obs=OBS[:2]))
    assert changed.status_code == 409
    assert changed.headers["content-type"] == "application/problem+json"
    assert changed.json()["type"] == "urn:spectator:problem:episode-conflict"
    assert changed.json()["episode_id"] == "ep-1"
    generated = client.post("/v1/episodes", json=_episode(episode_id=None))
    assert generated.status_code == 201 and len(generated.json()["episode_id"]) == 32
    assert generated.json()["source"] == "api"
    rows = _stored(label_url)
    assert [r.episode_id for r in rows] == ["ep-1", generated.json()["episode_id"]]
    x = decode_observations(bytes(rows[0].observations), rows[0].steps, rows[0].obs_dim)
    np.testing.assert_array_equal(x, np.asarray(OBS, np.float32))
    assert rows[0].digest == episode_digest("cart", x)
    assert rows[0].source == "ppo" and rows[0].session_id is None
    assert _episodes_of(client, "cart") == 2
    stats = client.get("/v1/labels/stats").json()  # the task form is counted there too
    assert stats["total"] == 0 and stats["tasks"]["cart"] == {
        "episodes": 2,
        "labels": {"return": 0, "preference": 0, "rating": 0},
    }
    assert client.get("/v1/labels/stats", params={"model": "cart-csc"}).json()["tasks"] == {
        "cart": {"episodes": 2, "labels": {"return": 0, "preference": 0, "rating": 0}}
    }
    metrics = client.get("/metrics").text  # new rows only, not the repeat
    assert 'spectator_episodes_stored_total{source="ppo",task="cart"} 1.0' in metrics
    assert 'spectator_episodes_stored_total{source="api",task="cart"} 1.0' in metrics


def test_an_episode_of_a_built_in_task(make_client: AppFactory, label_url: str) -> None:
    client = make_client(label_store=label_url)
    answer = client.post("/v1/episodes", json={"task": "key", "observations": [[0.1, 0.2]]})
    assert answer.status_code == 201, answer.text
    assert _episodes_of(client, "key") == 1


@pytest.mark.parametrize(
    ("change", "status", "slug", "detail"),
    [
        ({"task": "nope"}, 404, "task-not-found", "no task 'nope'"),
        ({"task": "Cart"}, 422, "invalid-request", "task"),
        (
            {"observations": [[0.0, 0.1, 0.2]]},
            422,
            "observation-length",
            "task cart observes 4 features, got 3",
        ),
        (
            {"observations": [[0.0] * 4, [0.0] * 5]},
            422,
            "observation-length",
            "observations[1]: task cart observes 4 features, got 5",
        ),
        ({"observations": [[0.0, 1e39, 0.0, 0.0]]}, 422, "observation-not-finite", "[0][1] (v)"),
        ({"observations": []}, 422, "invalid-request", "empty"),
        ({"observations": [[0.0] * 4] * 6}, 422, "label-too-long", "at most 5 steps"),
        ({"observations": [["a", 0, 0, 0]]}, 422, "invalid-request", "observations"),
        ({"episode_id": "has space"}, 422, "invalid-request", "episode_id"),
        ({"episode_id": "stats"}, 422, "invalid-request", "reserved"),
        ({"source": ""}, 422, "invalid-request", "source"),
        ({"return": 1.0}, 422, "invalid-request", "return"),
    ],
)
def test_bad_episodes_are_problems_and_store_nothing(
    make_client: AppFactory,
    tmp_path: Path,
    change: dict,
    status: int,
    slug: str,
    detail: str,
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = _cart_client(make_client, url, max_label_steps=5)
    answer = client.post("/v1/episodes", json=_episode() | change)
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"] == "application/problem+json"
    assert answer.json()["type"] == f"urn:spectator:problem:{slug}"
    assert detail in answer.json()["detail"]
    assert _stored(url) == []


def test_nan_literals_in_an_episode_are_422(make_client: AppFactory, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = _cart_client(make_client, url)
    for literal in ("NaN", "Infinity", "-Infinity", "1e400"):
        raw = f'{{"task": "cart", "observations": [[0.1, 0.2, {literal}, 0.3]]}}'.encode()
        answer = client.post(
            "/v1/episodes", content=raw, headers={"content-type": "application/json"}
        )
        assert answer.status_code == 422, answer.text
        assert answer.json()["type"].endswith(":observation-not-finite")
        assert answer.json()["at"] == [0, 2]
    batch = b'{"episodes": [{"task": "cart", "observations": [[NaN, 0, 0, 0]]}]}'
    answer = client.post(
        "/v1/episodes", content=batch, headers={"content-type": "application/json"}
    )
    assert answer.status_code == 200 and answer.json()["errors"] == 1
    assert answer.json()["items"][0]["type"].endswith(":observation-not-finite")
    assert _stored(url) == []


# -- batches -------------------------------------------------------------------------------
def test_a_batch_answers_per_item_and_a_bad_item_stores_nothing(
    make_client: AppFactory, label_url: str
) -> None:
    client = _cart_client(make_client, label_url)
    batch = {
        "episodes": [
            _episode("b-1"),
            _episode("b-2", obs=[[0.0, 0.1, 0.2]]),  # 3 features: refused
            _episode("b-3", obs=OBS[:1], source="import"),
            {"task": "nope", "observations": OBS},
            {"observations": OBS, "colour": "red"},
            _episode("b-1"),  # the same episode twice in one batch: stored once
            _episode("b-3", obs=OBS[:2]),  # the same id with other content: a conflict
        ]
    }
    answer = client.post("/v1/episodes", json=batch)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["errors"] == 4
    items = body["items"]
    assert len(items) == 7
    assert items[0]["episode_id"] == "b-1" and items[0]["duplicate"] is False
    assert items[0]["steps"] == 3 and items[0]["task"] == "cart"
    assert items[1]["type"].endswith(":observation-length")
    assert (
        items[1]["status"] == 422 and "task cart observes 4 features, got 3" in items[1]["detail"]
    )
    assert {"type", "title", "status", "detail"} <= set(items[1])
    assert items[2]["episode_id"] == "b-3" and items[2]["source"] == "import"
    assert items[3]["type"].endswith(":task-not-found") and items[3]["status"] == 404
    assert items[4]["type"].endswith(":invalid-request") and items[4]["status"] == 422
    assert items[5] == items[0] | {"duplicate": True}
    assert items[6]["type"].endswith(":episode-conflict") and items[6]["status"] == 409
    assert [r.episode_id for r in _stored(label_url)] == ["b-1", "b-3"]

    # A retried batch is stored once: every good item is a duplicate now.
    retried = client.post("/v1/episodes", json=batch).json()
    assert retried["errors"] == 4
    assert retried["items"][0] == items[0] | {"duplicate": True}
    assert retried["items"][2] == items[2] | {"duplicate": True}
    assert [r.episode_id for r in _stored(label_url)] == ["b-1", "b-3"]
    assert _episodes_of(client, "cart") == 2


def test_a_batch_without_ids_stores_each_item(make_client: AppFactory, label_url: str) -> None:
    client = _cart_client(make_client, label_url)
    batch = {"episodes": [_episode(None, obs=OBS[: i + 1]) for i in range(3)]}
    items = client.post("/v1/episodes", json=batch).json()["items"]
    assert [i["steps"] for i in items] == [1, 2, 3]
    assert len({i["episode_id"] for i in items}) == 3
    assert _episodes_of(client, "cart") == 3


@pytest.mark.parametrize(
    "body",
    [
        {"episodes": []},
        {"episodes": [_episode(f"e{i}") for i in range(1001)]},
        {"episodes": [1, 2]},
        {"episodes": "all"},
        {"episodes": [_episode()], "task": "cart"},
    ],
)
def test_malformed_batches_are_422_as_a_whole(
    make_client: AppFactory, tmp_path: Path, body: dict
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = _cart_client(make_client, url, max_body_bytes=10_000_000)
    answer = client.post("/v1/episodes", json=body)
    assert answer.status_code == 422, answer.text
    assert answer.json()["type"].endswith(":invalid-request")
    assert _stored(url) == []


def test_a_thousand_episodes_in_one_batch(make_client: AppFactory, label_url: str) -> None:
    client = _cart_client(make_client, label_url, max_body_bytes=10_000_000)
    batch = {"episodes": [_episode(f"k{i}", obs=[[i, 0, 0, 0]]) for i in range(1000)]}
    answer = client.post("/v1/episodes", json=batch).json()
    assert answer["errors"] == 0 and len(answer["items"]) == 1000
    assert _episodes_of(client, "cart") == 1000


# -- the store directly --------------------------------------------------------------------
@pytest.fixture
def episode_store(label_url: str) -> Iterator[EpisodeStore]:
    labels = LabelStore(label_url)
    yield EpisodeStore(labels)
    labels.close()


def _new(episode_id: str, x: np.ndarray) -> NewEpisode:
    x = np.asarray(x, np.float32)
    return NewEpisode(
        episode_id=episode_id,
        task="cart",
        source="api",
        steps=x.shape[0],
        obs_dim=x.shape[1],
        observations=encode_observations(x),
        digest=episode_digest("cart", x),
    )


def test_concurrent_labels_of_one_episode_store_one_row(episode_store: EpisodeStore) -> None:
    x = np.float32(OBS)
    results: list[Any] = []
    lock = threading.Lock()

    def submit() -> None:
        write = AddLabelledEpisode(_new("racing", x), NewReturn("racing", 1.5, "api"))
        (result,) = episode_store.write([write])
        with lock:
            results.append(result)

    threads = [threading.Thread(target=submit) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(isinstance(r, ReturnWritten) for r in results), results
    assert sum(r.created for r in results) == 1
    assert episode_store.counts("cart")["cart"].episodes == 1
    assert episode_store.counts("cart")["cart"].labels == 1
    labels = read_task_labels(episode_store.labels.engine, "cart")
    assert [(t.episode_id, t.return_value) for t in labels] == [("racing", 1.5)]
    np.testing.assert_array_equal(labels[0].observations, x)


def test_a_write_is_all_or_nothing_when_the_database_fails(
    episode_store: EpisodeStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = 0
    original = EpisodeStore._add_episode

    def failing(conn: Any, ep: NewEpisode, now: float) -> Any:
        nonlocal calls
        calls += 1
        if calls == 2:
            raise LabelStoreUnavailableError("the disk went away")
        return original(conn, ep, now)

    monkeypatch.setattr(EpisodeStore, "_add_episode", staticmethod(failing))
    with pytest.raises(LabelStoreUnavailableError):
        episode_store.write(
            [AddEpisode(_new("one", np.zeros((1, 4)))), AddEpisode(_new("two", np.zeros((1, 4))))]
        )
    monkeypatch.undo()
    assert episode_store.get("one") is None  # rolled back with the other
    assert episode_store.counts() == {}


# -- recorded sessions ---------------------------------------------------------------------
def _record(client: Any, obs: list[list[float]], record: bool = True) -> str:
    sid: str = client.post("/v1/sessions", json={"model": "key-csc", "record": record}).json()[
        "session_id"
    ]
    if obs:
        step = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": obs})
        assert step.is_success, step.text
    return sid


SESSION_OBS = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]


def test_a_recorded_session_is_labelled_by_its_id_after_delete(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    sid = _record(client, SESSION_OBS)
    assert client.post("/v1/labels", json={"episode_id": sid, "return": 1.0}).status_code == 404
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200
    assert client.get(f"/v1/sessions/{sid}").status_code == 404  # gone
    (row,) = _stored(label_url)
    assert (row.episode_id, row.task, row.source, row.session_id) == (sid, "key", "session", sid)
    x = decode_observations(bytes(row.observations), row.steps, row.obs_dim)
    np.testing.assert_array_equal(x, np.float32(SESSION_OBS))
    assert row.digest == episode_digest("key", x)

    label = client.post("/v1/labels", json={"episode_id": sid, "return": 4.0, "source": "rater"})
    assert label.status_code == 201, label.text
    assert label.json() | {"created_at": "…"} == {
        "episode_id": sid,
        "task": "key",
        "return": 4.0,
        "source": "rater",
        "steps": 3,
        "created_at": "…",
        "duplicate": False,
    }
    again = client.post("/v1/labels", json={"episode_id": sid, "return": 4.0, "source": "rater"})
    assert again.status_code == 200 and again.json()["duplicate"] is True
    other = client.post("/v1/labels", json={"episode_id": sid, "return": 5.0, "source": "rater"})
    assert other.status_code == 409 and other.json()["type"].endswith(":label-conflict")
    engine = make_reader_engine(label_url)
    labels = read_task_labels(engine, "key")
    engine.dispose()
    assert [(t.episode_id, t.return_value, t.source) for t in labels] == [(sid, 4.0, "rater")]
    task = client.get("/v1/tasks/key").json()
    assert task["episodes"] == 1 and task["labels"] == {"return": 1, "preference": 0, "rating": 0}


def test_only_recorded_sessions_with_steps_become_episodes(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url, max_label_steps=4)
    plain = _record(client, SESSION_OBS, record=False)
    empty = _record(client, [])
    long = _record(client, SESSION_OBS * 2)  # 6 steps, 4 kept: not a whole episode
    for sid in (plain, empty, long):
        assert client.delete(f"/v1/sessions/{sid}").status_code == 200
    assert _stored(label_url) == []
    kept = _record(client, SESSION_OBS)
    assert client.delete(f"/v1/sessions/{kept}").status_code == 200
    assert [r.episode_id for r in _stored(label_url)] == [kept]


def test_a_recorded_session_that_expires_becomes_an_episode(
    make_client: AppFactory, label_url: str, clock: FakeClock
) -> None:
    client = make_client(label_store=label_url, clock=clock, session_ttl_s=600)
    sid = _record(client, SESSION_OBS)
    untouched = _record(client, [])
    clock.advance(601)
    sessions = client.app.state.spectator.sessions
    assert client.portal is not None
    assert client.portal.call(sessions.sweep) == 2
    assert client.get(f"/v1/sessions/{sid}").status_code == 410
    assert [r.episode_id for r in _stored(label_url)] == [sid]
    assert untouched != sid
    answer = client.post("/v1/labels", json={"episode_id": sid, "return": 2.0})
    assert answer.status_code == 201 and answer.json()["steps"] == 3


def test_a_session_found_expired_by_a_request_is_stored_at_the_next_sweep(
    make_client: AppFactory, label_url: str, clock: FakeClock
) -> None:
    client = make_client(label_store=label_url, clock=clock, session_ttl_s=600)
    sid = _record(client, SESSION_OBS)
    clock.advance(601)
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"t": 3, "observations": [[0, 0]]}
        ).status_code
        == 410
    )
    assert _stored(label_url) == []
    assert client.portal is not None
    client.portal.call(client.app.state.spectator.sessions.sweep)
    assert [r.episode_id for r in _stored(label_url)] == [sid]


def test_a_session_episode_waits_while_the_label_store_is_down(
    make_client: AppFactory, label_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    client = make_client(label_store=label_url)
    sid = _record(client, SESSION_OBS)

    def down(self: EpisodeStore, writes: Any) -> Any:
        raise LabelStoreUnavailableError("down for the test")

    monkeypatch.setattr(EpisodeStore, "write", down)
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200  # the session closes
    monkeypatch.undo()
    assert _stored(label_url) == []
    episodes = client.app.state.episodes
    assert client.portal is not None
    client.portal.call(episodes.retry_pending)
    assert [r.episode_id for r in _stored(label_url)] == [sid]
    assert client.post("/v1/labels", json={"episode_id": sid, "return": 1.0}).status_code == 201


def test_a_recorded_redis_session_becomes_an_episode_on_delete(
    make_client: AppFactory, label_url: str, redis_url: str, redis_prefix: str
) -> None:
    client = make_client(label_store=label_url, session_store=redis_url, redis_prefix=redis_prefix)
    sid = _record(client, SESSION_OBS[:2])
    step = client.post(f"/v1/sessions/{sid}/steps", json={"t": 2, "observations": [SESSION_OBS[2]]})
    assert step.is_success
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200
    (row,) = _stored(label_url)
    assert row.episode_id == sid and row.steps == 3
    x = decode_observations(bytes(row.observations), row.steps, row.obs_dim)
    np.testing.assert_array_equal(x, np.float32(SESSION_OBS))
    assert client.post("/v1/labels", json={"episode_id": sid, "return": 1.0}).status_code == 201


def test_session_ids_are_valid_episode_ids() -> None:
    import re

    from spectator.service.labels.label_schemas import EPISODE_ID_PATTERN
    from spectator.service.sessions import SESSION_ID_PATTERN, new_session_id

    for _ in range(2000):
        sid = new_session_id()
        assert SESSION_ID_PATTERN.fullmatch(sid) and re.fullmatch(EPISODE_ID_PATTERN, sid), sid


# -- tokens and a down store ---------------------------------------------------------------
def test_episode_writes_need_a_token_when_tokens_are_set(
    make_client: AppFactory, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = _cart_client(make_client, url, api_tokens=TOKEN)
    for body in (_episode(), {"episodes": [_episode()]}):
        refused = client.post("/v1/episodes", json=body)
        assert refused.status_code == 401
        assert refused.headers["www-authenticate"].startswith("Bearer")
        wrong = client.post("/v1/episodes", json=body, headers={"Authorization": "Bearer no"})
        assert wrong.status_code == 401
    assert _stored(url) == []
    ok = client.post("/v1/episodes", json=_episode(), headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 201


def test_a_down_label_store_answers_503_and_stores_nothing(make_client: AppFactory) -> None:
    client = make_client(label_store="postgresql://postgres@127.0.0.1:1/nothing")
    for body in (
        {"task": "key", "observations": [[0.1, 0.2]]},
        {"episodes": [{"task": "key", "observations": [[0.1, 0.2]]}]},
    ):
        answer = client.post("/v1/episodes", json=body)
        assert answer.status_code == 503 and answer.headers["retry-after"] == "1"
        assert answer.json()["type"].endswith(":label-store-unavailable")
    sid = _record(client, SESSION_OBS)
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200  # closing never waits
