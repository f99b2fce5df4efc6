"""The label database's format is pinned: the table's DDL on SQLite and PostgreSQL, and a
database written before spectator.labelstore existed still opens, reads and verifies."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.schema import CreateIndex, CreateTable

from spectator.labelstore import (
    LABELS,
    METADATA,
    PREFERENCES,
    RATINGS,
    TASK_SCALES,
    content_digest,
    decode_observations,
    make_engine,
    make_reader_engine,
)


def _ddl(id_type: str, double: str, blob: str) -> str:
    # SQLAlchemy's layout: one column or constraint a line, each but the last ending ", ".
    lines = [
        f"id {id_type} NOT NULL",
        "episode_id VARCHAR(128) NOT NULL",
        "model VARCHAR(80) NOT NULL",
        "model_version INTEGER NOT NULL",
        "source VARCHAR(64) NOT NULL",
        f"return_value {double} NOT NULL",
        "steps INTEGER NOT NULL",
        "obs_dim INTEGER NOT NULL",
        f"observations {blob} NOT NULL",
        "digest VARCHAR(64) NOT NULL",
        "session_id VARCHAR(64)",
        f"created_at {double} NOT NULL",
        "PRIMARY KEY (id)",
        "CONSTRAINT uq_spectator_labels_episode_id UNIQUE (episode_id)",
    ]
    return "CREATE TABLE spectator_labels (\n\t" + ", \n\t".join(lines) + "\n)"


SQLITE_DDL = _ddl("INTEGER", "DOUBLE", "BLOB")
POSTGRES_DDL = _ddl("BIGSERIAL", "DOUBLE PRECISION", "BYTEA")
INDEX_DDL = "CREATE INDEX ix_spectator_labels_model_source ON spectator_labels (model, source)"


def test_the_label_table_keeps_its_ddl_on_both_databases() -> None:
    for dialect, ddl in [(sqlite.dialect(), SQLITE_DDL), (postgresql.dialect(), POSTGRES_DDL)]:
        assert str(CreateTable(LABELS).compile(dialect=dialect)).strip() == ddl
        (index,) = LABELS.indexes
        assert str(CreateIndex(index).compile(dialect=dialect)) == INDEX_DDL
    # Later tables sit beside it; the labels table itself never changes.
    assert list(METADATA.tables) == [
        "spectator_labels",
        "spectator_tasks",
        "spectator_episodes",
        "spectator_returns",
        "spectator_preferences",
        "spectator_ratings",
        "spectator_task_scales",
    ]


def _table(name: str, lines: list[str]) -> str:
    return f"CREATE TABLE {name} (\n\t" + ", \n\t".join(lines) + "\n)"


def _feedback_ddl(id_type: str, double: str) -> dict[str, str]:
    """The DDL of the label kinds' tables (issue 21), as literals: pinned from their first
    release on, like the labels table's."""
    return {
        "spectator_preferences": _table(
            "spectator_preferences",
            [
                f"id {id_type} NOT NULL",
                "preference_id VARCHAR(128) NOT NULL",
                "task VARCHAR(64) NOT NULL",
                "episode_a VARCHAR(128) NOT NULL",
                "episode_b VARCHAR(128) NOT NULL",
                "preferred VARCHAR(3) NOT NULL",
                "source VARCHAR(64) NOT NULL",
                "digest VARCHAR(64) NOT NULL",
                f"created_at {double} NOT NULL",
                "PRIMARY KEY (id)",
                "CONSTRAINT uq_spectator_preferences_preference_id UNIQUE (preference_id)",
                "CONSTRAINT ck_spectator_preferences_preferred CHECK "
                "(preferred IN ('a', 'b', 'tie'))",
                "CONSTRAINT ck_spectator_preferences_two_episodes CHECK (episode_a <> episode_b)",
            ],
        ),
        "spectator_ratings": _table(
            "spectator_ratings",
            [
                f"id {id_type} NOT NULL",
                "episode_id VARCHAR(128) NOT NULL",
                "task VARCHAR(64) NOT NULL",
                "rating INTEGER NOT NULL",
                "source VARCHAR(64) NOT NULL",
                f"created_at {double} NOT NULL",
                "PRIMARY KEY (id)",
                "CONSTRAINT uq_spectator_ratings_episode_id UNIQUE (episode_id)",
                "CONSTRAINT ck_spectator_ratings_rating CHECK (rating >= 0)",
            ],
        ),
        "spectator_task_scales": _table(
            "spectator_task_scales",
            [
                "task VARCHAR(64) NOT NULL",
                "scale TEXT NOT NULL",
                f"created_at {double} NOT NULL",
                "PRIMARY KEY (task)",
            ],
        ),
    }


def test_the_label_kinds_tables_keep_their_ddl_on_both_databases() -> None:
    indexes = {
        "spectator_preferences": [
            "CREATE INDEX ix_spectator_preferences_task ON spectator_preferences (task)"
        ],
        "spectator_ratings": ["CREATE INDEX ix_spectator_ratings_task ON spectator_ratings (task)"],
        "spectator_task_scales": [],
    }
    for dialect, ddl in [
        (sqlite.dialect(), _feedback_ddl("INTEGER", "DOUBLE")),
        (postgresql.dialect(), _feedback_ddl("BIGSERIAL", "DOUBLE PRECISION")),
    ]:
        for table in (PREFERENCES, RATINGS, TASK_SCALES):
            assert str(CreateTable(table).compile(dialect=dialect)).strip() == ddl[table.name]
            found = [str(CreateIndex(i).compile(dialect=dialect)) for i in table.indexes]
            assert found == indexes[table.name]


def test_an_older_database_gains_the_new_tables_and_keeps_its_rows(tmp_path: Path) -> None:
    # A database of the labels table alone, as the first releases wrote it: create_all adds
    # the tables it lacks and leaves the old one (and its row) exactly as it was.
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as conn:
        conn.execute(SQLITE_DDL)
        conn.execute(INDEX_DDL)
        conn.execute(
            "INSERT INTO spectator_labels (episode_id, model, model_version, source, "
            "return_value, steps, obs_dim, observations, digest, session_id, created_at) "
            "VALUES ('ep-1', 'key-csc', 1, 'rater', 1.5, 1, 1, x'00000000', 'd', NULL, 1.7e9)"
        )
    conn.close()
    writer = make_engine(f"sqlite:///{path}")
    METADATA.create_all(writer, checkfirst=True)
    writer.dispose()
    with sqlite3.connect(path) as conn:
        tables = dict(conn.execute("SELECT name, sql FROM sqlite_master WHERE type = 'table'"))
        rows = conn.execute("SELECT episode_id, return_value FROM spectator_labels").fetchall()
    conn.close()
    assert tables["spectator_labels"] == SQLITE_DDL and rows == [("ep-1", 1.5)]
    for name, ddl in _feedback_ddl("INTEGER", "DOUBLE").items():
        assert tables[name] == ddl


def test_a_database_written_before_the_shared_package_opens_and_verifies(tmp_path: Path) -> None:
    # A row exactly as the service stored it before spectator.labelstore: the DDL and bytes
    # are literals, not computed by the code under test.
    path = tmp_path / "old.sqlite"
    blob = bytes.fromhex("000000000000803e0000003f0000403f0000803f0000a03f")  # (3, 2) float32
    digest = "5b237c51de936b2b7134f84c141bdd2ecaad2826b5517f312d866c1fc989b90c"
    with sqlite3.connect(path) as conn:
        conn.execute(SQLITE_DDL)
        conn.execute(INDEX_DDL)
        conn.execute(
            "INSERT INTO spectator_labels (episode_id, model, model_version, source, "
            "return_value, steps, obs_dim, observations, digest, session_id, created_at) "
            "VALUES ('ep-1', 'key-csc', 1, 'rater', 1.5, 3, 2, ?, ?, NULL, 1.7e9)",
            (blob, digest),
        )
    conn.close()

    writer = make_engine(f"sqlite:///{path}")
    METADATA.create_all(writer, checkfirst=True)  # what the service does on first use: nothing
    writer.dispose()
    reader = make_reader_engine(f"sqlite:///{path}")
    with reader.connect() as conn:
        row = conn.execute(select(LABELS)).one()
    reader.dispose()
    x = decode_observations(bytes(row.observations), row.steps, row.obs_dim)
    np.testing.assert_array_equal(x, np.arange(6, dtype=np.float32).reshape(3, 2) / 4)
    assert content_digest(row.model, row.source, row.return_value, x) == row.digest == digest
    with sqlite3.connect(path) as conn:
        (sql,) = conn.execute("SELECT sql FROM sqlite_master WHERE type = 'table'").fetchone()
    conn.close()
    assert sql == SQLITE_DDL
