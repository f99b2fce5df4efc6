"""A task's labelled trajectories, from both forms a label can take, each once, verified."""

from __future__ import annotations

import time

import numpy as np
import pytest
from sqlalchemy import Connection, insert, update

from spectator.labelstore import (
    EPISODES,
    LABELS,
    METADATA,
    RETURNS,
    CorruptLabelError,
    content_digest,
    encode_observations,
    episode_digest,
    make_engine,
    model_task,
    read_task_labels,
)


def _episode(
    conn: Connection, episode_id: str, task: str, x: np.ndarray, ret: float | None
) -> None:
    conn.execute(
        insert(EPISODES).values(
            episode_id=episode_id, task=task, source="policy", steps=len(x), obs_dim=x.shape[1],
            observations=encode_observations(x), digest=episode_digest(task, x),
            session_id=None, created_at=time.time(),
        )
    )  # fmt: skip
    if ret is not None:
        conn.execute(
            insert(RETURNS).values(
                episode_id=episode_id, task=task, return_value=ret, source="rater",
                created_at=time.time(),
            )
        )  # fmt: skip


def _model_label(conn: Connection, episode_id: str, model: str, x: np.ndarray, ret: float) -> None:
    conn.execute(
        insert(LABELS).values(
            episode_id=episode_id, model=model, model_version=1, source="api", return_value=ret,
            steps=len(x), obs_dim=x.shape[1], observations=encode_observations(x),
            digest=content_digest(model, "api", ret, x), session_id=None,
            created_at=time.time(),
        )
    )  # fmt: skip


def test_both_forms_are_read_by_task_each_once(label_url: str) -> None:
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    x = np.arange(6, dtype=np.float32).reshape(3, 2)
    with engine.begin() as conn:
        _episode(conn, "e1", "cart", x, 1.0)
        _episode(conn, "e2", "cart", x + 1, None)  # not labelled yet
        _episode(conn, "e3", "other", x, 3.0)
        _model_label(conn, "m1", "cart-csc", x * 2, 2.0)
        _model_label(conn, "e1", "cart-ins", x, 9.0)  # the same episode id: the episode wins
        _model_label(conn, "m2", "cart_pole-csc", x, 4.0)  # another task with the prefix
    labels = read_task_labels(engine, "cart")
    assert [(lab.episode_id, lab.return_value) for lab in labels] == [("e1", 1.0), ("m1", 2.0)]
    np.testing.assert_array_equal(labels[1].observations, x * 2)
    assert labels[0].source == "rater"
    assert read_task_labels(engine, "nothing") == []
    engine.dispose()


def test_a_row_that_does_not_match_its_digest_is_refused(label_url: str) -> None:
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    x = np.ones((2, 3), dtype=np.float32)
    with engine.begin() as conn:
        _episode(conn, "e1", "cart", x, 1.0)
        conn.execute(update(EPISODES).values(observations=encode_observations(x * 0)))
    with pytest.raises(CorruptLabelError, match="e1"):
        read_task_labels(engine, "cart")
    engine.dispose()


def test_an_older_database_without_the_episode_tables_reads(label_url: str) -> None:
    engine = make_engine(label_url)
    LABELS.create(engine)
    with engine.begin() as conn:
        _model_label(conn, "m1", "key-csc", np.zeros((4, 2), np.float32), 0.5)
    assert [lab.episode_id for lab in read_task_labels(engine, "key")] == ["m1"]
    engine.dispose()


def test_a_models_task_is_its_name_before_the_architecture() -> None:
    assert model_task("key-csc") == "key"
    assert model_task("lunar_lander-emb") == "lunar_lander"
