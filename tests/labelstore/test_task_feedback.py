"""The readers of a task's preferences, ratings, scale and stored episodes (issue 21), on
SQLite and PostgreSQL: what they read is exactly what the rows hold, in insertion order,
only the task's, digest-checked; an older database without the tables reads as empty."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from sqlalchemy import Connection, insert, update

from spectator.labelstore import (
    DEFAULT_SCALE,
    EPISODES,
    LABELS,
    METADATA,
    PREFERENCES,
    RATINGS,
    TASK_SCALES,
    CorruptLabelError,
    TaskPreference,
    TaskRating,
    encode_observations,
    episode_digest,
    make_engine,
    preference_digest,
    read_task_episodes,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
)


def _episode(conn: Connection, episode_id: str, task: str, x: np.ndarray) -> None:
    conn.execute(
        insert(EPISODES).values(
            episode_id=episode_id, task=task, source="policy", steps=len(x), obs_dim=x.shape[1],
            observations=encode_observations(x), digest=episode_digest(task, x),
            session_id=None, created_at=time.time(),
        )
    )  # fmt: skip


def _preference(
    conn: Connection, pid: str, task: str, a: str, b: str, preferred: str, source: str
) -> None:
    conn.execute(
        insert(PREFERENCES).values(
            preference_id=pid, task=task, episode_a=a, episode_b=b, preferred=preferred,
            source=source, digest=preference_digest(task, a, b, preferred, source),
            created_at=time.time(),
        )
    )  # fmt: skip


def _rating(conn: Connection, episode_id: str, task: str, rating: int, source: str) -> None:
    conn.execute(
        insert(RATINGS).values(
            episode_id=episode_id, task=task, rating=rating, source=source, created_at=time.time()
        )
    )


def test_preferences_ratings_scales_and_episodes_read_back_by_task(label_url: str) -> None:
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    x = np.arange(6, dtype=np.float32).reshape(3, 2) / 4
    with engine.begin() as conn:
        _episode(conn, "e2", "cart", x + 1)  # stored first: the readers keep this order
        _episode(conn, "e1", "cart", x)
        _episode(conn, "e3", "cart", x[:1] - 2)
        _episode(conn, "o1", "other", x)
        _preference(conn, "p2", "cart", "e2", "e1", "b", "bob")
        _preference(conn, "p1", "cart", "e1", "e3", "tie", "alice")
        _preference(conn, "q1", "other", "o1", "o2", "a", "alice")
        _rating(conn, "e3", "cart", 2, "alice")
        _rating(conn, "e1", "cart", 0, "bob")
        _rating(conn, "o1", "other", 1, "alice")
        conn.execute(
            insert(TASK_SCALES).values(
                task="other", scale=json.dumps(["poor", "ok", "great", "perfect"]), created_at=0.0
            )
        )

    assert read_task_preferences(engine, "cart") == [
        TaskPreference("p2", "e2", "e1", "b", "bob"),
        TaskPreference("p1", "e1", "e3", "tie", "alice"),
    ]
    assert read_task_ratings(engine, "cart") == [
        TaskRating("e3", 2, "alice"),
        TaskRating("e1", 0, "bob"),
    ]
    assert read_task_scale(engine, "cart") == DEFAULT_SCALE == ("bad", "neutral", "good")
    assert read_task_scale(engine, "other") == ("poor", "ok", "great", "perfect")

    episodes = read_task_episodes(engine, "cart")
    assert list(episodes) == ["e2", "e1", "e3"]
    np.testing.assert_array_equal(episodes["e2"], x + 1)
    np.testing.assert_array_equal(episodes["e3"], x[:1] - 2)
    assert episodes["e1"].dtype == np.float32 and episodes["e1"].shape == (3, 2)
    # Only the ids asked for, of this task, in insertion order; others are left out.
    some = read_task_episodes(engine, "cart", ["e3", "o1", "e2", "missing", "e3"])
    assert list(some) == ["e2", "e3"]
    np.testing.assert_array_equal(some["e3"], x[:1] - 2)
    assert read_task_episodes(engine, "cart", []) == {}
    assert read_task_preferences(engine, "nothing") == [] and read_task_ratings(engine, "x") == []
    engine.dispose()


def test_many_ids_are_read_in_chunks(label_url: str) -> None:
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    with engine.begin() as conn:
        for i in range(1203):
            _episode(conn, f"e{i}", "cart", np.full((1, 1), i, np.float32))
    wanted = [f"e{i}" for i in range(0, 1203, 2)] + ["nope"]
    found = read_task_episodes(engine, "cart", wanted)
    assert list(found) == [f"e{i}" for i in range(0, 1203, 2)]
    assert [float(v[0, 0]) for v in found.values()] == list(map(float, range(0, 1203, 2)))
    engine.dispose()


def test_rows_that_do_not_match_their_digest_are_refused(label_url: str) -> None:
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    x = np.ones((2, 3), dtype=np.float32)
    with engine.begin() as conn:
        _episode(conn, "e1", "cart", x)
        _episode(conn, "e2", "cart", x * 2)
        _preference(conn, "p1", "cart", "e1", "e2", "a", "alice")
    with engine.begin() as conn:
        conn.execute(update(PREFERENCES).values(preferred="b"))  # the answer flipped
        conn.execute(
            update(EPISODES)
            .where(EPISODES.c.episode_id == "e2")
            .values(observations=encode_observations(x * 3))
        )
    with pytest.raises(CorruptLabelError, match="p1"):
        read_task_preferences(engine, "cart")
    with pytest.raises(CorruptLabelError, match="e2"):
        read_task_episodes(engine, "cart")
    assert list(read_task_episodes(engine, "cart", ["e1"])) == ["e1"]  # e2 is not read
    engine.dispose()


def test_an_older_database_without_the_new_tables_reads_as_empty(label_url: str) -> None:
    engine = make_engine(label_url)
    LABELS.create(engine)
    assert read_task_preferences(engine, "key") == []
    assert read_task_ratings(engine, "key") == []
    assert read_task_scale(engine, "key") == DEFAULT_SCALE
    assert read_task_episodes(engine, "key") == {}
    engine.dispose()


def test_the_preference_digest_covers_every_field() -> None:
    base = ("cart", "e1", "e2", "a", "alice")
    digests = {preference_digest(*base)}
    for i, other in enumerate(["dart", "e9", "e9", "b", "bob"]):
        changed = list(base)
        changed[i] = other
        digests.add(preference_digest(*changed))
    assert len(digests) == 6
    # a and b are ordered: the same pair the other way round is another preference
    assert preference_digest("cart", "e1", "e2", "a", "s") != preference_digest(
        "cart", "e2", "e1", "a", "s"
    )
