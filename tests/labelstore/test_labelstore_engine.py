"""Engines from a URL: the writer's SQLite runs WAL with synchronous=FULL, a reader never
creates a database, URLs are normalised and redacted; against SQLite and the real PostgreSQL."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, insert, select

from spectator.labelstore import (
    DEFAULT_URL,
    LABELS,
    METADATA,
    LabelDatabaseMissingError,
    content_digest,
    encode_observations,
    make_engine,
    make_reader_engine,
    normalise_url,
    redact_url,
    sqlite_path,
)
from spectator.service.settings import DEFAULT_LABEL_STORE


def test_urls_are_normalised_redacted_and_located() -> None:
    assert normalise_url("postgres://u@h/db") == "postgresql+psycopg://u@h/db"
    assert normalise_url("postgresql://u@h/db") == "postgresql+psycopg://u@h/db"
    assert normalise_url("sqlite:///a.sqlite") == "sqlite:///a.sqlite"
    assert redact_url("postgresql://user:secret@host/db") == "postgresql://user:***@host/db"
    assert redact_url("postgresql://user@host/db") == "postgresql://user@host/db"
    assert sqlite_path("sqlite:///data/labels.sqlite") == Path("data/labels.sqlite")
    assert sqlite_path("sqlite:////abs/labels.sqlite") == Path("/abs/labels.sqlite")
    assert sqlite_path("sqlite://") is None and sqlite_path("sqlite:///:memory:") is None
    assert sqlite_path("postgresql://u@h/db") is None


def test_the_default_url_is_the_servers() -> None:
    assert DEFAULT_URL == DEFAULT_LABEL_STORE == "sqlite:///data/labels.sqlite"


def test_the_writers_sqlite_is_durable(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'labels.sqlite'}")
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
    engine.dispose()


def test_a_reader_never_creates_a_database(tmp_path: Path) -> None:
    missing = tmp_path / "none.sqlite"
    with pytest.raises(LabelDatabaseMissingError) as info:
        make_reader_engine(f"sqlite:///{missing}")
    assert info.value.url == f"sqlite:///{missing}" and isinstance(info.value, FileNotFoundError)
    assert not missing.exists()
    for memory in ("sqlite://", "sqlite:///:memory:"):
        with pytest.raises(LabelDatabaseMissingError):
            make_reader_engine(memory)


def test_a_reader_reads_what_the_writer_wrote(label_url: str) -> None:
    x = np.arange(8, dtype=np.float32).reshape(4, 2)
    writer = make_engine(label_url)
    METADATA.create_all(writer, checkfirst=True)
    row = {
        "episode_id": "ep-1",
        "model": "key-csc",
        "model_version": 1,
        "source": "rater",
        "return_value": 2.5,
        "steps": 4,
        "obs_dim": 2,
        "observations": encode_observations(x),
        "digest": content_digest("key-csc", "rater", 2.5, x),
        "session_id": None,
        "created_at": 1.7e9,
    }
    with writer.begin() as conn:
        conn.execute(insert(LABELS).values(**row))
    writer.dispose()
    reader = make_reader_engine(label_url)
    with reader.connect() as conn:
        stored = conn.execute(select(LABELS)).one()._asdict()
        assert conn.execute(select(func.count()).select_from(LABELS)).scalar() == 1
    reader.dispose()
    assert stored.pop("id") == 1
    assert stored | {"observations": bytes(stored["observations"])} == row
