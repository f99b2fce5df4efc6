"""The label database's tables (SQLAlchemy Core), all in one :data:`METADATA`.

Holds :data:`LABELS` (the ``spectator_labels`` table). ``METADATA.create_all`` creates every
table the database holds; the service calls it on first use.

One row of :data:`LABELS` is one labelled trajectory::

    id             integer primary key (insertion order)
    episode_id     unique: the idempotency key (a retry with the same id is stored once)
    model          <task>-<arch>; model_version: the version whose observation spec it passed
    source         who labelled it (oracle, rater, survey…), for stats and filtering
    return_value   the label (float64), in task units
    steps, obs_dim T and D
    observations   T·D float32, little-endian, row-major: 4·T·D bytes (encoding.py)
    digest         sha256 of (model, source, T, D, return, observations): a retry is the same
                   label exactly when its digest is; a reader can verify every row with it
    session_id     the recorded session it came from, if any
    created_at     unix seconds (float64)

Existing databases must keep opening: change a column, constraint or index only together with
a migration of the stored rows (tests/labelstore pins the schema).
"""

from __future__ import annotations

from sqlalchemy import (
    BigInteger,
    Column,
    Double,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    UniqueConstraint,
)

__all__ = ["LABELS", "LABEL_TABLE", "METADATA"]

#: Every table of the label database.
METADATA = MetaData()

LABEL_TABLE = "spectator_labels"

LABELS = Table(
    LABEL_TABLE,
    METADATA,
    # BIGINT on PostgreSQL; SQLite autoincrements only an INTEGER PRIMARY KEY (the rowid).
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("episode_id", String(128), nullable=False),
    Column("model", String(80), nullable=False),
    Column("model_version", Integer, nullable=False),
    Column("source", String(64), nullable=False),
    Column("return_value", Double, nullable=False),
    Column("steps", Integer, nullable=False),
    Column("obs_dim", Integer, nullable=False),
    Column("observations", LargeBinary, nullable=False),
    Column("digest", String(64), nullable=False),
    Column("session_id", String(64), nullable=True),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("episode_id", name="uq_spectator_labels_episode_id"),
    Index("ix_spectator_labels_model_source", "model", "source"),
)
