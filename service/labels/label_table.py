"""The label table (SQLAlchemy Core), its byte encoding, and engines for SQLite and PostgreSQL.

Holds :data:`LABELS` (the ``spectator_labels`` table), :func:`content_digest`,
:func:`encode_observations` / :func:`decode_observations`, :func:`normalise_url`,
:func:`redact_url` and :func:`make_engine`.

One row is one labelled trajectory::

    id             integer primary key (insertion order)
    episode_id     unique: the idempotency key (a retry with the same id is stored once)
    model          <task>-<arch>; model_version: the version whose observation spec it passed
    source         who labelled it (oracle, rater, survey…), for stats and filtering
    return_value   the label (float64), in task units
    steps, obs_dim T and D; observations: T·D float32, little-endian, row-major (4·T·D bytes)
    digest         sha256 of (model, source, T, D, return, observations): a retry is the same
                   label exactly when its digest is; a reader can verify every row with it
    session_id     the recorded session it came from, if any
    created_at     unix seconds (float64)

Training reads this table without importing the service (DESIGN §1), so
``training/label_export.py`` declares the same table and digest; a test holds the two equal.
Change both together, never one.

Durability: SQLite runs in WAL mode with ``synchronous=FULL``, so a commit returns only
after the write-ahead log is on disk; PostgreSQL commits are durable by default
(``synchronous_commit=on``). A label is acknowledged only after its commit.
"""

from __future__ import annotations

import hashlib
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import (
    BigInteger,
    Column,
    Double,
    Engine,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    UniqueConstraint,
    create_engine,
    event,
)
from sqlalchemy.engine import make_url
from sqlalchemy.pool import StaticPool

__all__ = [
    "LABELS",
    "LABEL_METADATA",
    "LABEL_TABLE",
    "content_digest",
    "decode_observations",
    "encode_observations",
    "make_engine",
    "normalise_url",
    "redact_url",
    "sqlite_path",
]

LABEL_TABLE = "spectator_labels"
LABEL_METADATA = MetaData()

LABELS = Table(
    LABEL_TABLE,
    LABEL_METADATA,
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

_DIGEST_HEADER = struct.Struct("<IId")


def content_digest(model: str, source: str, ret: float, observations: NDArray[np.float32]) -> str:
    """sha256 (hex) of what makes two submissions the same label."""
    x = np.ascontiguousarray(observations, dtype="<f4")  # T,D
    h = hashlib.sha256(b"spectator-label-v1\0")
    h.update(model.encode() + b"\0" + source.encode() + b"\0")
    h.update(_DIGEST_HEADER.pack(x.shape[0], x.shape[1], float(ret)))
    h.update(x.tobytes())
    return h.hexdigest()


def encode_observations(observations: NDArray[np.float32]) -> bytes:
    """(T, D) → 4·T·D bytes, float32 little-endian, row-major."""
    return np.ascontiguousarray(observations, dtype="<f4").tobytes()


def decode_observations(blob: bytes, steps: int, obs_dim: int) -> NDArray[np.float32]:
    """The inverse of :func:`encode_observations`; raises ``ValueError`` on a wrong size."""
    if len(blob) != 4 * steps * obs_dim:
        raise ValueError(f"{len(blob)} bytes cannot hold {steps} × {obs_dim} float32")
    return np.frombuffer(blob, "<f4").astype(np.float32).reshape(steps, obs_dim)


def normalise_url(url: str) -> str:
    """``postgresql://`` and ``postgres://`` → ``postgresql+psycopg://`` (psycopg 3)."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    return url


def redact_url(url: str) -> str:
    """The URL without its password, for logs and answers."""
    return re.sub(r"//([^:@/]*):[^@/]*@", r"//\1:***@", url)


def sqlite_path(url: str) -> Path | None:
    """The file of an SQLite URL; None for PostgreSQL or an in-memory database."""
    parsed = make_url(normalise_url(url))
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database)


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    # FULL: every commit syncs the WAL, so an acknowledged label survives a power cut, not
    # only a crash of the process (NORMAL, WAL's usual setting, can lose the last commits).
    cursor.execute("PRAGMA synchronous=FULL")
    cursor.close()


def make_engine(url: str) -> Engine:
    """An engine for an SQLite file or a PostgreSQL database; touches nothing until used.

    ``url`` is ``sqlite:///relative/path.sqlite``, ``sqlite:////absolute/path.sqlite`` or
    ``postgresql://user@host:5432/db`` (``?options=-csearch_path%3Dschema`` picks a schema).
    """
    parsed = make_url(normalise_url(url))
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database or ""
        if database in ("", ":memory:"):
            # One shared connection, or every pooled connection would see its own database.
            engine = create_engine(
                parsed, connect_args={"check_same_thread": False}, poolclass=StaticPool
            )
        else:
            engine = create_engine(
                parsed, connect_args={"timeout": 15.0, "check_same_thread": False}
            )
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(
        parsed,
        pool_pre_ping=True,
        pool_size=4,
        max_overflow=4,
        connect_args={"connect_timeout": 5},
    )
