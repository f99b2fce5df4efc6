"""The preference, rating and scale calls of both clients against the real app (Starlette's
TestClient through a recording transport), issue 21: what they send, what the server stores
(read back with the training side's readers), retries stored once, and the exceptions."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES, Forwarder

from spectator.client import (
    AsyncRewardClient,
    Conflict,
    LabelConflict,
    NotFound,
    RewardClient,
    ValidationError,
)
from spectator.client.api_calls import is_problem, preference_items, rating_items
from spectator.labelstore import (
    TaskPreference,
    TaskRating,
    episode_digest,
    make_reader_engine,
    read_task_episodes,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
)

pytest.importorskip("spectator.service.api.routes.preferences")


def _store(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'labels.sqlite'}"  # app_settings' label store


def _read(url: str, reader: Any, *args: Any) -> Any:
    engine = make_reader_engine(url)
    try:
        return reader(engine, *args)
    finally:
        engine.dispose()


def _inline_id(x: np.ndarray, task: str = "counter") -> str:
    return "obs-" + episode_digest(task, np.asarray(x, np.float32))[:32]


X = np.arange(6, dtype=np.float32).reshape(3, 2) / 10


def test_preferences_on_the_real_app(
    reward_client: RewardClient, forwarder: Forwarder, tmp_path: Path
) -> None:
    rc = reward_client
    url = _store(tmp_path)
    rc.create_task("counter", 2)
    rc.add_episodes("counter", [{"observations": X, "episode_id": "e1"},
                                {"observations": X + 1, "episode_id": "e2"}])  # fmt: skip
    first = rc.prefer("counter", "e1", "e2", "a", source="alice", preference_id="p1")
    assert first["preference_id"] == "p1" and first["duplicate"] is False
    assert rc.prefer("counter", "e1", "e2", "a", source="alice", preference_id="p1") == first | {
        "duplicate": True
    }
    inline = rc.prefer("counter", X + 2, "e1", "b")  # an array: stored with it, once
    assert inline["a"] == _inline_id(X + 2) and len(inline["preference_id"]) == 32
    sent = forwarder.seen[-1].body
    assert sent["a"] == (X + 2).tolist() and "source" not in sent  # the server's default
    with pytest.raises(LabelConflict) as conflict:
        rc.prefer("counter", "e1", "e2", "b", source="alice", preference_id="p1")
    assert conflict.value.type == "preference-conflict"
    with pytest.raises(ValidationError) as same:
        rc.prefer("counter", "e1", "e1", "a")
    assert same.value.type == "self-comparison"
    with pytest.raises(NotFound):
        rc.prefer("counter", "e1", "never-stored", "a")
    with pytest.raises(NotFound):
        rc.prefer("nosuch", "e1", "e2", "a")
    rc.add_episodes("key", [{"observations": X, "episode_id": "k1"}])
    with pytest.raises(ValidationError) as mismatch:
        rc.prefer("counter", "e1", "k1", "a")
    assert mismatch.value.type == "episode-task-mismatch"

    batch = rc.prefer_many(
        "counter",
        [
            ("e2", "e1", "tie"),
            {"a": X + 3, "b": "e2", "preferred": "a", "source": "bob", "preference_id": "p9"},
            ("e1", "e1", "a"),
        ],
        source="carol",
    )
    assert batch["errors"] == 1 and is_problem(batch["items"][2])
    assert batch["items"][0]["source"] == "carol" and batch["items"][1]["source"] == "bob"
    calls = forwarder.count("POST", "/v1/preferences")
    resent = rc.prefer_many("counter", [{"a": X + 3, "b": "e2", "preferred": "a",
                                         "source": "bob", "preference_id": "p9"}])  # fmt: skip
    assert resent["items"][0]["duplicate"] is True
    assert forwarder.count("POST", "/v1/preferences") == calls + 1  # one batch call

    stored = _read(url, read_task_preferences, "counter")
    assert [p for p in stored if p.preference_id in ("p1", "p9")] == [
        TaskPreference("p1", "e1", "e2", "a", "alice"),
        TaskPreference("p9", _inline_id(X + 3), "e2", "a", "bob"),
    ]
    assert [(p.a, p.b, p.preferred, p.source) for p in stored] == [
        ("e1", "e2", "a", "alice"),
        (_inline_id(X + 2), "e1", "b", "api"),
        ("e2", "e1", "tie", "carol"),
        (_inline_id(X + 3), "e2", "a", "bob"),
    ]
    episodes = _read(url, read_task_episodes, "counter")
    np.testing.assert_array_equal(episodes[_inline_id(X + 3)], X + 3)
    task = rc.task("counter")
    assert task["labels"] == {"return": 0, "preference": 4, "rating": 0}
    assert task["by_source"]["preference"] == {"alice": 1, "api": 1, "bob": 1, "carol": 1}
    assert task["episodes"] == 4


def test_ratings_and_scales_on_the_real_app(reward_client: RewardClient, tmp_path: Path) -> None:
    rc = reward_client
    url = _store(tmp_path)
    rc.create_task("counter", 2)
    rc.add_episodes("counter", [{"observations": X, "episode_id": "e1"}])
    made = rc.set_scale("counter", ["awful", "meh", "fine", "great"])
    assert made["scale"] == ["awful", "meh", "fine", "great"] and made["duplicate"] is False
    assert rc.set_scale("counter", ("awful", "meh", "fine", "great"))["duplicate"] is True
    with pytest.raises(Conflict) as conflict:
        rc.set_scale("counter", ["bad", "good"])
    assert conflict.value.type == "scale-conflict"
    with pytest.raises(ValidationError):
        rc.set_scale("counter", ["one"])
    with pytest.raises(TypeError):
        rc.set_scale("counter", "bad,good")

    rated = rc.rate("counter", "e1", "great", source="ann")
    assert (rated["rating"], rated["index"], rated["steps"]) == ("great", 3, 3)
    assert rc.rate("counter", "e1", 3, source="ann")["duplicate"] is True
    with pytest.raises(LabelConflict) as clash:
        rc.rate("counter", "e1", "meh", source="ann")
    assert clash.value.type == "rating-conflict"
    with pytest.raises(ValidationError) as off:
        rc.rate("counter", "e1", "good")
    assert off.value.type == "rating-out-of-scale"
    assert off.value.problem["scale"] == ["awful", "meh", "fine", "great"]
    inline = rc.rate("counter", X * 2, np.int64(1))
    assert inline["episode_id"] == _inline_id(X * 2) and inline["rating"] == "meh"

    batch = rc.rate_many(
        "counter",
        [(X * 3, "fine"), {"episode": X * 4, "rating": 0, "source": "bo"}, ("nope", 1)],
        source="cy",
    )
    assert batch["errors"] == 1 and batch["items"][2]["type"].endswith(":episode-not-found")
    assert _read(url, read_task_ratings, "counter") == [
        TaskRating("e1", 3, "ann"),
        TaskRating(_inline_id(X * 2), 1, "api"),
        TaskRating(_inline_id(X * 3), 2, "cy"),
        TaskRating(_inline_id(X * 4), 0, "bo"),
    ]
    assert _read(url, read_task_scale, "counter") == ("awful", "meh", "fine", "great")
    task = rc.task("counter")
    assert task["ratings"] == {"awful": 1, "meh": 1, "fine": 1, "great": 1}
    assert task["labels"]["rating"] == 4 and task["scale"] == ["awful", "meh", "fine", "great"]


def test_the_item_builders_refuse_what_they_cannot_send() -> None:
    with pytest.raises(ValueError, match="preference 0"):
        preference_items("t", [{"a": "e1", "b": "e2"}])
    with pytest.raises(ValueError, match="preference 0"):
        preference_items("t", [{"a": "e1", "b": "e2", "preferred": "a", "colour": 1}])
    with pytest.raises(TypeError, match="preference 1"):
        preference_items("t", [("e1", "e2", "a"), ("e1", "e2")])
    with pytest.raises(TypeError, match="rating"):
        rating_items("t", [("e1", 1.5)])
    with pytest.raises(TypeError, match="rating"):
        rating_items("t", [("e1", True)])
    with pytest.raises(ValueError, match="rating 0"):
        rating_items("t", [{"episode": "e1"}])
    ids = {item["preference_id"] for item in preference_items("t", [("a", "b", "a")] * 3)}
    assert len(ids) == 3  # each made up once, and kept on a resend of the same items


def test_the_async_client_has_the_same_calls(forwarder: Forwarder, tmp_path: Path) -> None:
    url = _store(tmp_path)

    async def main() -> None:
        async with AsyncRewardClient(
            "http://spectator.test", transport=httpx.MockTransport(forwarder), retries=FAST_RETRIES
        ) as arc:
            await arc.create_task("counter", 2)
            await arc.add_episodes("counter", [{"observations": X, "episode_id": "e1"}])
            assert (await arc.set_scale("counter", ["no", "yes"]))["scale"] == ["no", "yes"]
            p = await arc.prefer("counter", "e1", X + 1, "b", preference_id="ap1")
            assert p["b"] == _inline_id(X + 1)
            many = await arc.prefer_many("counter", [(X + 1, "e1", "a"), ("e1", "e1", "a")])
            assert many["errors"] == 1
            r = await arc.rate("counter", "e1", "yes")
            assert r["index"] == 1
            rated = await arc.rate_many("counter", [(X + 1, 0), ("e1", "no")])
            assert rated["errors"] == 1 and rated["items"][1]["type"].endswith(":rating-conflict")
            with pytest.raises(ValidationError):
                await arc.rate("counter", "e1", "maybe")
            with pytest.raises(Conflict):
                await arc.set_scale("counter", ["a", "b", "c"])

    asyncio.run(main())
    preferences = _read(url, read_task_preferences, "counter")
    assert [p.preference_id for p in preferences][:1] == ["ap1"] and len(preferences) == 2
    assert [(r.episode_id, r.rating) for r in _read(url, read_task_ratings, "counter")] == [
        ("e1", 1),
        (_inline_id(X + 1), 0),
    ]
