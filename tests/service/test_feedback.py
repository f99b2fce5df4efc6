"""``POST /v1/preferences``, ``POST /v1/ratings`` and ``PUT /v1/tasks/{name}/scale`` against
SQLite and the real PostgreSQL (issue 21): what is stored (compared row by row and through
the training side's readers), idempotent retries (200, the first answer's body), conflicts
(409), every bad input a 4xx problem that stores nothing, batches of good and bad items,
the per-kind counts of ``GET /v1/tasks/{name}``, tokens, a race, and a store that is down."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_helpers import AppFactory
from sqlalchemy import select

from spectator.labelstore import (
    EPISODES,
    PREFERENCES,
    RATINGS,
    TASK_SCALES,
    TaskPreference,
    TaskRating,
    encode_observations,
    episode_digest,
    make_reader_engine,
    read_task_episodes,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
)
from spectator.service.labels.episode_store import NewEpisode
from spectator.service.labels.feedback_store import (
    EpisodeRef,
    FeedbackStore,
    NewPreference,
    NewRating,
    PreferenceWritten,
    RatingWritten,
)
from spectator.service.labels.label_store import LabelStore

TOKEN = "a-feedback-token-0123456789"
PAIR = {"name": "pair", "obs_dim": 2, "obs_names": ["x", "y"]}
OTHER = {"name": "other", "obs_dim": 2}
X1 = [[0.0, 0.5], [0.25, 0.75]]
X2 = [[1.0, -1.0]]
X3 = [[2.0, 2.0], [3.0, 3.0], [4.0, 4.0]]
PROBLEM = "urn:spectator:problem:"


def _client(make_client: AppFactory, url: str, **settings: Any) -> Any:
    """An app on ``url`` with tasks pair and other, and stored episodes e1, e2 (pair) and
    o1 (other)."""
    client = make_client(label_store=url, **settings)
    headers = {"Authorization": f"Bearer {TOKEN}"} if "api_tokens" in settings else {}
    for task in (PAIR, OTHER):
        assert client.post("/v1/tasks", json=task, headers=headers).status_code == 201
    episodes = [
        {"task": "pair", "observations": X1, "episode_id": "e1", "source": "ppo"},
        {"task": "pair", "observations": X2, "episode_id": "e2", "source": "ppo"},
        {"task": "other", "observations": X1, "episode_id": "o1"},
    ]
    stored = client.post("/v1/episodes", json={"episodes": episodes}, headers=headers)
    assert stored.status_code == 200 and stored.json()["errors"] == 0, stored.text
    return client


def _rows(url: str, table: Any) -> list[Any]:
    store = LabelStore(url)
    try:
        store.ensure_schema()
        with store.engine.connect() as conn:
            return list(conn.execute(select(table).order_by(*table.primary_key)).all())
    finally:
        store.close()


def _counts(url: str) -> tuple[int, int, int, int]:
    """Rows of EPISODES, PREFERENCES, RATINGS, TASK_SCALES."""
    return tuple(len(_rows(url, t)) for t in (EPISODES, PREFERENCES, RATINGS, TASK_SCALES))  # type: ignore[return-value]


def _read(url: str, reader: Any, *args: Any) -> Any:
    engine = make_reader_engine(url)
    try:
        return reader(engine, *args)
    finally:
        engine.dispose()


def _inline_id(task: str, x: list[list[float]]) -> str:
    return "obs-" + episode_digest(task, np.asarray(x, np.float32))[:32]


def _pref(a: Any, b: Any, preferred: str, **extra: Any) -> dict[str, Any]:
    return {"task": "pair", "a": a, "b": b, "preferred": preferred} | extra


def _problem(answer: Any, status: int, slug: str) -> dict[str, Any]:
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = answer.json()
    assert body["type"] == PROBLEM + slug and body["status"] == status
    return body


# -- preferences ---------------------------------------------------------------------------
def test_a_preference_between_stored_episodes_is_stored_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    body = {"task": "pair", "a": "e1", "b": "e2", "preferred": "a", "source": "alice"}
    first = client.post("/v1/preferences", json=body | {"preference_id": "p1"})
    assert first.status_code == 201, first.text
    answer = first.json()
    assert answer == {
        "preference_id": "p1",
        "task": "pair",
        "a": "e1",
        "b": "e2",
        "preferred": "a",
        "source": "alice",
        "created_at": answer["created_at"],
        "duplicate": False,
    }
    again = client.post("/v1/preferences", json=body | {"preference_id": "p1"})
    assert again.status_code == 200 and again.json() == answer | {"duplicate": True}
    (row,) = _rows(label_url, PREFERENCES)
    assert (row.preference_id, row.task, row.episode_a, row.episode_b) == ("p1", "pair", "e1", "e2")
    assert (row.preferred, row.source) == ("a", "alice")
    assert _read(label_url, read_task_preferences, "pair") == [
        TaskPreference("p1", "e1", "e2", "a", "alice")
    ]
    # Without an id the server makes one up: stored again (the client always sends one).
    tie = client.post(
        "/v1/preferences", json={"task": "pair", "a": "e2", "b": "e1", "preferred": "tie"}
    )
    assert tie.status_code == 201 and len(tie.json()["preference_id"]) == 32
    assert tie.json()["source"] == "api"
    assert [p.preferred for p in _read(label_url, read_task_preferences, "pair")] == ["a", "tie"]
    metrics = client.get("/metrics").text  # new rows only, not the repeat
    assert 'spectator_preferences_stored_total{source="alice",task="pair"} 1.0' in metrics


def test_inline_episodes_are_stored_with_the_preference_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    body = {"task": "pair", "a": X3, "b": "e1", "preferred": "b", "preference_id": "p-inline"}
    first = client.post("/v1/preferences", json=body | {"source": "bob"})
    assert first.status_code == 201, first.text
    new_id = _inline_id("pair", X3)
    assert first.json()["a"] == new_id and first.json()["b"] == "e1"
    again = client.post("/v1/preferences", json=body | {"source": "bob"})
    assert again.status_code == 200 and again.json() == first.json() | {"duplicate": True}
    episodes = _rows(label_url, EPISODES)
    assert [e.episode_id for e in episodes] == ["e1", "e2", "o1", new_id]
    assert (episodes[-1].task, episodes[-1].source, episodes[-1].steps) == ("pair", "bob", 3)
    stored = _read(label_url, read_task_episodes, "pair", [new_id])
    np.testing.assert_array_equal(stored[new_id], np.float32(X3))
    # Both inline, one of them seen before: only the new one is stored.
    both = client.post("/v1/preferences", json={"task": "pair", "a": X3, "b": X2, "preferred": "a"})
    assert both.status_code == 201 and both.json()["a"] == new_id
    assert both.json()["b"] == _inline_id("pair", X2) != "e2"  # X2 is e2's content, not its id
    assert len(_rows(label_url, EPISODES)) == 5
    assert client.get("/v1/tasks/pair").json()["episodes"] == 4


@pytest.mark.parametrize(
    ("body", "status", "slug"),
    [
        ({"a": "e1", "b": "o1"}, 422, "episode-task-mismatch"),  # o1 is of task other
        ({"a": "o1", "b": X3}, 422, "episode-task-mismatch"),
        ({"task": "other", "a": "o1", "b": "e1"}, 422, "episode-task-mismatch"),
        ({"a": "e1", "b": "never-stored"}, 404, "episode-not-found"),
        ({"a": "nope", "b": X3}, 404, "episode-not-found"),
        ({"a": "e1", "b": "e1"}, 422, "self-comparison"),
        ({"a": X3, "b": X3}, 422, "self-comparison"),
        ({"a": X3, "b": _inline_id("pair", X3)}, 422, "self-comparison"),
        ({"task": "nosuch"}, 404, "task-not-found"),
        ({"preferred": "c"}, 422, "invalid-request"),
        ({"preferred": None}, 422, "invalid-request"),
        ({"a": 3}, 422, "invalid-request"),
        ({"a": "bad id!"}, 422, "invalid-request"),
        ({"b": [[1.0, 2.0, 3.0]]}, 422, "observation-length"),
        ({"b": [[1.0, 1e39]]}, 422, "observation-not-finite"),
        ({"b": []}, 422, "invalid-request"),
        ({"source": ""}, 422, "invalid-request"),
        ({"colour": "red"}, 422, "invalid-request"),
    ],
)
def test_bad_preferences_are_problems_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, body: dict[str, Any], status: int, slug: str
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    client = _client(make_client, url)
    before = _counts(url)
    good = {"task": "pair", "a": "e1", "b": X3, "preferred": "a", "preference_id": "p1"}
    answer = client.post("/v1/preferences", json=good | body)
    problem = _problem(answer, status, slug)
    assert _counts(url) == before, problem
    if slug == "observation-length":
        assert problem["detail"].startswith("b[0]: task pair observes 2 features, got 3")
    if slug == "episode-task-mismatch":
        assert "is an episode of task" in problem["detail"]


def test_a_preference_id_with_other_content_is_a_conflict(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    body = {"task": "pair", "a": "e1", "b": "e2", "preferred": "a", "preference_id": "p1"}
    assert client.post("/v1/preferences", json=body).status_code == 201
    before = _counts(label_url)
    for other in (
        {"preferred": "b"},
        {"preferred": "tie"},
        {"a": "e2", "b": "e1"},
        {"source": "someone-else"},
        {"b": X3},  # a new episode too: not stored either
    ):
        answer = client.post("/v1/preferences", json=body | other)
        problem = _problem(answer, 409, "preference-conflict")
        assert problem["preference_id"] == "p1" and "'e1'" in problem["detail"]
    assert _counts(label_url) == before
    assert _read(label_url, read_task_preferences, "pair") == [
        TaskPreference("p1", "e1", "e2", "a", "api")
    ]


def test_a_preference_batch_answers_per_item_and_is_stored_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    items = [
        {"task": "pair", "a": "e1", "b": "e2", "preferred": "a", "preference_id": "b1"},
        {"task": "pair", "a": "e1", "b": "o1", "preferred": "b", "preference_id": "b2"},
        {"task": "pair", "a": X3, "b": "e2", "preferred": "tie", "preference_id": "b3"},
        {"task": "pair", "a": "e1", "b": "e1", "preferred": "a", "preference_id": "b4"},
        {"task": "pair", "a": "missing", "b": "e2", "preferred": "a", "preference_id": "b5"},
        {"task": "pair", "a": "e2", "preferred": "a"},  # no b
        {"task": "pair", "a": _inline_id("pair", X3), "b": "e1", "preferred": "b",
         "preference_id": "b6"},  # the episode item 3 brought along
    ]  # fmt: skip
    answer = client.post("/v1/preferences", json={"preferences": items})
    assert answer.status_code == 200, answer.text
    out = answer.json()
    assert out["errors"] == 4
    kinds = [i.get("type", "ok").removeprefix(PROBLEM) for i in out["items"]]
    assert kinds == [
        "ok",
        "episode-task-mismatch",
        "ok",
        "self-comparison",
        "episode-not-found",
        "invalid-request",
        "ok",
    ]
    assert [i["duplicate"] for i in out["items"] if "type" not in i] == [False] * 3
    new_id = _inline_id("pair", X3)
    assert _read(label_url, read_task_preferences, "pair") == [
        TaskPreference("b1", "e1", "e2", "a", "api"),
        TaskPreference("b3", new_id, "e2", "tie", "api"),
        TaskPreference("b6", new_id, "e1", "b", "api"),
    ]
    before = _counts(label_url)
    retried = client.post("/v1/preferences", json={"preferences": items}).json()
    assert retried["errors"] == 4 and _counts(label_url) == before
    assert [i["duplicate"] for i in retried["items"] if "type" not in i] == [True] * 3
    for malformed in ({"preferences": []}, {"preferences": "all"}, {"preferences": [{}] * 1001}):
        _problem(client.post("/v1/preferences", json=malformed), 422, "invalid-request")
    assert _counts(label_url) == before


# -- ratings -------------------------------------------------------------------------------
def test_a_rating_is_one_per_episode_by_name_or_index(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    first = client.post(
        "/v1/ratings", json={"task": "pair", "episode_id": "e1", "rating": "good", "source": "r"}
    )
    assert first.status_code == 201, first.text
    answer = first.json()
    assert answer == {
        "episode_id": "e1",
        "task": "pair",
        "rating": "good",
        "index": 2,
        "source": "r",
        "steps": 2,
        "created_at": answer["created_at"],
        "duplicate": False,
    }
    again = client.post(
        "/v1/ratings", json={"task": "pair", "episode_id": "e1", "rating": 2, "source": "r"}
    )  # the same level by its index: a repeat
    assert again.status_code == 200 and again.json() == answer | {"duplicate": True}
    before = _counts(label_url)
    for other in ({"rating": "bad", "source": "r"}, {"rating": "good", "source": "s"}):
        answer_409 = client.post("/v1/ratings", json={"task": "pair", "episode_id": "e1"} | other)
        problem = _problem(answer_409, 409, "rating-conflict")
        assert "already rated 'good'" in problem["detail"]
    assert _counts(label_url) == before
    by_index = client.post("/v1/ratings", json={"task": "pair", "episode_id": "e2", "rating": 0})
    assert by_index.status_code == 201 and by_index.json()["rating"] == "bad"
    assert _read(label_url, read_task_ratings, "pair") == [
        TaskRating("e1", 2, "r"),
        TaskRating("e2", 0, "api"),
    ]
    rows = _rows(label_url, RATINGS)
    assert [(r.episode_id, r.task, r.rating, r.source) for r in rows] == [
        ("e1", "pair", 2, "r"),
        ("e2", "pair", 0, "api"),
    ]
    # The first rating fixed the default scale.
    assert [(s.task, s.scale) for s in _rows(label_url, TASK_SCALES)] == [
        ("pair", '["bad","neutral","good"]')
    ]
    metrics = client.get("/metrics").text
    assert 'spectator_ratings_stored_total{source="r",task="pair"} 1.0' in metrics


def test_a_rating_brings_its_episode_along(make_client: AppFactory, label_url: str) -> None:
    client = _client(make_client, label_url)
    body = {"task": "pair", "observations": X3, "rating": "neutral", "source": "cam"}
    first = client.post("/v1/ratings", json=body)
    assert first.status_code == 201, first.text
    new_id = _inline_id("pair", X3)
    assert first.json()["episode_id"] == new_id and first.json()["steps"] == 3
    again = client.post("/v1/ratings", json=body)
    assert again.status_code == 200 and again.json() == first.json() | {"duplicate": True}
    named = client.post("/v1/ratings", json=body | {"observations": X2, "episode_id": "mine"})
    assert named.status_code == 201 and named.json()["episode_id"] == "mine"
    episodes = _rows(label_url, EPISODES)
    assert [(e.episode_id, e.source) for e in episodes[3:]] == [(new_id, "cam"), ("mine", "cam")]
    stored = _read(label_url, read_task_episodes, "pair", [new_id, "mine"])
    np.testing.assert_array_equal(stored["mine"], np.float32(X2))
    assert _read(label_url, read_task_ratings, "pair") == [
        TaskRating(new_id, 1, "cam"),
        TaskRating("mine", 1, "cam"),
    ]
    # The same id with other observations is the episode's conflict.
    clash = client.post("/v1/ratings", json=body | {"observations": X1, "episode_id": "mine"})
    _problem(clash, 409, "episode-conflict")


@pytest.mark.parametrize(
    ("body", "status", "slug"),
    [
        ({"rating": "great"}, 422, "rating-out-of-scale"),
        ({"rating": 3}, 422, "rating-out-of-scale"),
        ({"rating": -1}, 422, "rating-out-of-scale"),
        ({"rating": "Good"}, 422, "rating-out-of-scale"),
        ({"rating": True}, 422, "invalid-request"),
        ({"rating": 1.0}, 422, "invalid-request"),
        ({"rating": ""}, 422, "invalid-request"),
        ({"episode_id": "o1"}, 422, "episode-task-mismatch"),
        ({"episode_id": "never-stored"}, 404, "episode-not-found"),
        ({"task": "nosuch"}, 404, "task-not-found"),
        ({"episode_id": None}, 422, "invalid-request"),  # neither id nor observations
        ({"episode_id": None, "observations": [[1.0]]}, 422, "observation-length"),
        ({"episode_id": None, "observations": [[1.0, 1e39]]}, 422, "observation-not-finite"),
        ({"score": 1}, 422, "invalid-request"),
    ],
)
def test_bad_ratings_are_problems_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, body: dict[str, Any], status: int, slug: str
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    client = _client(make_client, url)
    before = _counts(url)
    good = {"task": "pair", "episode_id": "e1", "rating": "good"}
    problem = _problem(client.post("/v1/ratings", json=good | body), status, slug)
    assert _counts(url) == before  # no rating, no episode, and no scale fixed either
    if slug == "rating-out-of-scale":
        assert problem["scale"] == ["bad", "neutral", "good"]
        assert "0 'bad', 1 'neutral', 2 'good'" in problem["detail"]


def test_a_rating_batch_answers_per_item(make_client: AppFactory, label_url: str) -> None:
    client = _client(make_client, label_url)
    items = [
        {"task": "pair", "episode_id": "e1", "rating": "good"},
        {"task": "pair", "episode_id": "e2", "rating": "excellent"},
        {"task": "pair", "observations": X3, "rating": 0, "source": "b"},
        {"task": "pair", "episode_id": "o1", "rating": 1},
        {"task": "pair", "episode_id": "e1", "rating": "bad"},  # e1 is rated by item 1
        {"task": "pair", "rating": 1},
    ]
    out = client.post("/v1/ratings", json={"ratings": items}).json()
    kinds = [i.get("type", "ok").removeprefix(PROBLEM) for i in out["items"]]
    assert kinds == [
        "ok",
        "rating-out-of-scale",
        "ok",
        "episode-task-mismatch",
        "rating-conflict",
        "invalid-request",
    ]
    assert out["errors"] == 4
    assert _read(label_url, read_task_ratings, "pair") == [
        TaskRating("e1", 2, "api"),
        TaskRating(_inline_id("pair", X3), 0, "b"),
    ]
    before = _counts(label_url)
    again = client.post("/v1/ratings", json={"ratings": items}).json()
    assert again["errors"] == 4 and _counts(label_url) == before


# -- scales --------------------------------------------------------------------------------
def test_a_scale_is_set_once_and_ratings_follow_it(make_client: AppFactory, label_url: str) -> None:
    client = _client(make_client, label_url)
    scale = ["awful", "poor", "fine", "great", "superb"]
    first = client.put("/v1/tasks/pair/scale", json={"scale": scale})
    assert first.status_code == 201, first.text
    answer = first.json()
    assert answer == {
        "task": "pair",
        "scale": scale,
        "created_at": answer["created_at"],
        "duplicate": False,
    }
    again = client.put("/v1/tasks/pair/scale", json={"scale": scale})
    assert again.status_code == 200 and again.json() == answer | {"duplicate": True}
    for other in (scale[::-1], scale[:4], ["bad", "neutral", "good"]):
        problem = _problem(
            client.put("/v1/tasks/pair/scale", json={"scale": other}), 409, "scale-conflict"
        )
        assert problem["scale"] == scale
    assert _read(label_url, read_task_scale, "pair") == tuple(scale)
    rated = client.post("/v1/ratings", json={"task": "pair", "episode_id": "e1", "rating": "great"})
    assert rated.status_code == 201 and rated.json()["index"] == 3
    assert (
        client.post("/v1/ratings", json={"task": "pair", "episode_id": "e2", "rating": 4}).json()[
            "rating"
        ]
        == "superb"
    )
    _problem(
        client.post("/v1/ratings", json={"task": "pair", "episode_id": "e2", "rating": "good"}),
        422,
        "rating-out-of-scale",
    )
    # A built-in task takes a scale too; the default once a rating has fixed it.
    assert (
        client.post("/v1/episodes", json={"task": "other", "observations": X2}).status_code == 201
    )
    assert (
        client.post(
            "/v1/ratings", json={"task": "other", "episode_id": "o1", "rating": "bad"}
        ).status_code
        == 201
    )
    _problem(client.put("/v1/tasks/other/scale", json={"scale": scale}), 409, "scale-conflict")
    same = client.put("/v1/tasks/other/scale", json={"scale": ["bad", "neutral", "good"]})
    assert same.status_code == 200 and same.json()["duplicate"] is True
    assert client.put("/v1/tasks/key/scale", json={"scale": ["lo", "hi"]}).status_code == 201
    assert _read(label_url, read_task_scale, "key") == ("lo", "hi")


@pytest.mark.parametrize(
    ("name", "body", "status", "slug"),
    [
        ("nosuch", {"scale": ["a", "b"]}, 404, "task-not-found"),
        ("pair", {"scale": ["only"]}, 422, "invalid-request"),
        ("pair", {"scale": []}, 422, "invalid-request"),
        ("pair", {"scale": ["a", "a"]}, 422, "invalid-request"),
        ("pair", {"scale": ["a", ""]}, 422, "invalid-request"),
        ("pair", {"scale": ["a", 2]}, 422, "invalid-request"),
        ("pair", {"scale": [f"l{i}" for i in range(65)]}, 422, "invalid-request"),
        ("pair", {"levels": ["a", "b"]}, 422, "invalid-request"),
        ("pair", {}, 422, "invalid-request"),
    ],
)
def test_bad_scales_are_problems_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, name: str, body: dict[str, Any], status: int, slug: str
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    client = _client(make_client, url)
    _problem(client.put(f"/v1/tasks/{name}/scale", json=body), status, slug)
    assert _rows(url, TASK_SCALES) == []


# -- counts in GET /v1/tasks/{name} --------------------------------------------------------
def test_the_task_counts_every_kind_by_source_and_ratings_by_level(
    make_client: AppFactory, label_url: str
) -> None:
    client = _client(make_client, label_url)
    assert (
        client.put("/v1/tasks/pair/scale", json={"scale": ["no", "meh", "yes"]}).status_code == 201
    )
    writes = [
        ("/v1/labels", {"episode_id": "e1", "return": 1.0, "source": "oracle"}),
        ("/v1/labels", {"task": "pair", "observations": X3, "return": 2.0, "source": "human"}),
        ("/v1/preferences", _pref("e1", "e2", "a", source="ann")),
        ("/v1/preferences", _pref("e2", "e1", "tie", source="ann")),
        ("/v1/preferences", _pref("e2", X2 + X2, "b", source="bo")),
        ("/v1/ratings", {"task": "pair", "episode_id": "e1", "rating": "yes", "source": "ann"}),
        ("/v1/ratings", {"task": "pair", "episode_id": "e2", "rating": "yes", "source": "bo"}),
        ("/v1/ratings", {"task": "pair", "observations": X1 + X2, "rating": 0, "source": "bo"}),
        ("/v1/ratings", {"task": "other", "episode_id": "o1", "rating": "good"}),
    ]  # fmt: skip
    for path, body in writes:
        answer = client.post(path, json=body)
        assert answer.status_code == 201, (path, answer.text)
    task = client.get("/v1/tasks/pair").json()
    assert task["episodes"] == 5  # e1, e2, the return's, the preference's and the rating's
    assert task["labels"] == {"return": 2, "preference": 3, "rating": 3}
    assert task["by_source"] == {
        "return": {"human": 1, "oracle": 1},
        "preference": {"ann": 2, "bo": 1},
        "rating": {"ann": 1, "bo": 2},
    }
    assert task["scale"] == ["no", "meh", "yes"]
    assert list(task["ratings"].items()) == [("no", 1), ("meh", 0), ("yes", 2)]  # scale order
    other = client.get("/v1/tasks/other").json()
    assert other["labels"] == {"return": 0, "preference": 0, "rating": 1}
    assert other["ratings"] == {"bad": 0, "neutral": 0, "good": 1}
    listed = {t["name"]: t for t in client.get("/v1/tasks").json()["tasks"]}
    assert listed["pair"] == task and listed["key"]["labels"]["rating"] == 0
    stats = client.get("/v1/labels/stats").json()["tasks"]
    assert stats["pair"] == {"episodes": 5, "labels": task["labels"]}


# -- tokens, races and a down store --------------------------------------------------------
def test_feedback_writes_need_a_token_when_tokens_are_set(
    make_client: AppFactory, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    client = _client(make_client, url, api_tokens=TOKEN)
    before = _counts(url)
    calls = [
        ("PUT", "/v1/tasks/pair/scale", {"scale": ["a", "b"]}),  # before a rating fixes one
        ("POST", "/v1/preferences", _pref("e1", "e2", "a")),
        ("POST", "/v1/preferences", {"preferences": [_pref("e1", "e2", "a")]}),
        ("POST", "/v1/ratings", {"task": "pair", "episode_id": "e1", "rating": 1}),
        ("POST", "/v1/ratings", {"ratings": [{"task": "pair", "episode_id": "e1", "rating": 1}]}),
    ]  # fmt: skip
    for method, path, body in calls:
        for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"}):
            refused = client.request(method, path, json=body, headers=headers)
            _problem(refused, 401, "unauthorized")
    assert _counts(url) == before
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for method, path, body in calls:
        assert client.request(method, path, json=body, headers=auth).is_success
    assert client.get("/v1/tasks/pair").json()["labels"]["preference"] == 2  # reads: open


def test_a_down_label_store_answers_503_and_stores_nothing(make_client: AppFactory) -> None:
    client = make_client(label_store="postgresql://postgres@127.0.0.1:1/nothing")
    for method, path, body in (
        ("POST", "/v1/preferences", {"task": "key", "a": [[0.1, 0.2]], "b": "e", "preferred": "a"}),
        ("POST", "/v1/ratings", {"ratings": [{"task": "key", "episode_id": "e", "rating": 1}]}),
        ("PUT", "/v1/tasks/key/scale", {"scale": ["a", "b"]}),
    ):
        answer = client.request(method, path, json=body)
        _problem(answer, 503, "label-store-unavailable")
        assert answer.headers["retry-after"] == "1"


def _inline(episode_id: str, x: list[list[float]]) -> NewEpisode:
    arr = np.asarray(x, np.float32)
    return NewEpisode(
        episode_id=episode_id,
        task="key",
        source="api",
        steps=arr.shape[0],
        obs_dim=arr.shape[1],
        observations=encode_observations(arr),
        digest=episode_digest("key", arr),
    )


def test_concurrent_writes_of_one_preference_and_rating_store_one_row(label_url: str) -> None:
    store = FeedbackStore(LabelStore(label_url))
    a, b = _inline("racing-a", X1), _inline("racing-b", X2)
    preference = NewPreference(
        "racing", "key", EpisodeRef("racing-a", a), EpisodeRef("racing-b", b), "a", "api"
    )
    rating = NewRating("key", EpisodeRef("racing-c", _inline("racing-c", X3)), "good", "api")
    results: list[Any] = []
    lock = threading.Lock()

    def submit() -> None:
        found = store.write([preference, rating])
        with lock:
            results.extend(found)

    threads = [threading.Thread(target=submit) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(isinstance(r, PreferenceWritten | RatingWritten) for r in results), results
    assert sum(r.created for r in results if isinstance(r, PreferenceWritten)) == 1
    assert sum(r.created for r in results if isinstance(r, RatingWritten)) == 1
    assert sum(len(r.new_episodes) for r in results) == 3
    engine = store.labels.engine
    assert read_task_preferences(engine, "key") == [
        TaskPreference("racing", "racing-a", "racing-b", "a", "api")
    ]
    assert read_task_ratings(engine, "key") == [TaskRating("racing-c", 2, "api")]
    assert sorted(read_task_episodes(engine, "key")) == ["racing-a", "racing-b", "racing-c"]
    store.labels.close()
