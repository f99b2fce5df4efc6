"""Engines for the label database from a URL: SQLite files or PostgreSQL, for writing or reading.

Holds :data:`DEFAULT_URL`, :func:`make_engine` (the writer's: the service),
:func:`make_reader_engine` (a reader's: ``spectator labels``, ``spectator retrain``),
:func:`normalise_url`, :func:`redact_url`, :func:`sqlite_path`, :class:`LabelDatabaseMissingError`.

A URL is ``sqlite:///relative/path.sqlite``, ``sqlite:////absolute/path.sqlite`` or
``postgresql://user@host:5432/db`` (psycopg 3; ``?options=-csearch_path%3Dname`` picks a schema).

Durability: the writer's SQLite connections run in WAL mode with ``synchronous=FULL``, so a
commit returns only after the write-ahead log is on disk; PostgreSQL commits are durable by
default (``synchronous_commit=on``). The service acknowledges a label only after its commit.
A reader never creates a database: it refuses an SQLite file that does not exist.

Schema: :func:`create_schema` creates the missing tables of ``METADATA`` under a lock (SQLite's
write lock, ``BEGIN IMMEDIATE``; a PostgreSQL advisory lock), so several processes meeting a
fresh database at once (``spectator serve --workers N``) create each table once, and none fails.
"""

from __future__ import annotations

import re
import sqlite3
import time
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import IntegrityError, OperationalError, ProgrammingError
from sqlalchemy.pool import StaticPool

from spectator.labelstore.tables import METADATA

__all__ = [
    "DEFAULT_URL",
    "LabelDatabaseMissingError",
    "create_schema",
    "make_engine",
    "make_reader_engine",
    "normalise_url",
    "redact_url",
    "sqlite_path",
]

#: Relative to the working directory, beside the datasets (``data/<task>.npz``): the server's
#: default store (``SPECTATOR_LABEL_STORE``), and where ``spectator labels`` and ``spectator
#: retrain`` look unless told otherwise.
DEFAULT_URL = "sqlite:///data/labels.sqlite"


class LabelDatabaseMissingError(FileNotFoundError):
    """A reader was pointed at an SQLite database that does not exist (``url``)."""

    def __init__(self, url: str) -> None:
        super().__init__(f"no label database at {url}")
        self.url = url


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


#: How long a new connection retries switching a fresh file to WAL (the busy timeout's 15 s).
_WAL_WAIT_S = 15.0


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    # The first connections to a fresh file race to switch it to WAL, and SQLite answers a
    # switch that meets another connection's lock with "database is locked" at once, without
    # waiting its busy timeout (found with 4 processes writing to fresh files at once:
    # tests/service/test_label_schema_race.py). Retried here, with a short backoff.
    deadline = time.monotonic() + _WAL_WAIT_S
    delay = 0.001
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            break
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                cursor.close()
                raise
            time.sleep(delay)
            delay = min(2 * delay, 0.05)
    # FULL: every commit syncs the WAL, so an acknowledged label survives a power cut, not
    # only a crash of the process (NORMAL, WAL's usual setting, can lose the last commits).
    cursor.execute("PRAGMA synchronous=FULL")
    cursor.close()


def make_engine(url: str) -> Engine:
    """The writer's engine for an SQLite file or a PostgreSQL database; touches nothing until
    used (an SQLite file is created by its first connection, its folder is the caller's)."""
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


def make_reader_engine(url: str) -> Engine:
    """A reader's engine: it leaves the journal mode as the writer set it and never creates an
    SQLite file (:class:`LabelDatabaseMissingError` for one that does not exist, or for an
    in-memory database, which would be empty)."""
    parsed = make_url(normalise_url(url))
    if parsed.get_backend_name() == "sqlite":
        if not parsed.database or not Path(parsed.database).is_file():
            raise LabelDatabaseMissingError(url)
        return create_engine(parsed, connect_args={"timeout": 15.0})
    return create_engine(parsed, pool_pre_ping=True, connect_args={"connect_timeout": 5})


#: The key of the PostgreSQL advisory lock that serialises schema creation: b"SPECTATR" read as
#: a big-endian 64-bit integer (any constant of our own would do).
SCHEMA_LOCK_KEY = 0x5350_4543_5441_5452


def _lock_schema(conn: Connection) -> None:
    """Makes ``conn``'s transaction the only one creating tables until it ends."""
    if conn.dialect.name == "sqlite":
        # The database's write lock, taken before create_all looks for the tables: another
        # process's check-then-create waits here (the busy timeout) instead of racing.
        conn.exec_driver_sql("BEGIN IMMEDIATE")
    elif conn.dialect.name == "postgresql":
        # Released by the commit; PostgreSQL's DDL is transactional, so the next creator
        # sees every table this one created.
        conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": SCHEMA_LOCK_KEY})


def _already_exists(exc: Exception) -> bool:
    """A table (or its type) was created by someone else between the check and the CREATE."""
    if isinstance(exc, IntegrityError):  # PostgreSQL: pg_type's unique index
        return True
    return "already exists" in str(getattr(exc, "orig", None) or exc)


def create_schema(engine: Engine, attempts: int = 3) -> None:
    """Creates the tables of ``METADATA`` that ``engine``'s database lacks (existing ones are
    never altered), safely when other processes do the same at once.

    The check and the CREATEs run in one transaction that holds a lock (see the module's
    docstring), so a second creator waits, then finds every table. A creator that does not take
    the lock (an older server, ``METADATA.create_all`` elsewhere) can still win a race; its
    "already exists" is then success, and the check runs again (``attempts`` times in all).
    Other database errors propagate.
    """
    for attempt in range(attempts):
        try:
            with engine.connect() as conn:
                _lock_schema(conn)
                METADATA.create_all(conn, checkfirst=True)
                conn.commit()
            return
        except (IntegrityError, OperationalError, ProgrammingError) as exc:
            if attempt + 1 >= attempts or not _already_exists(exc):
                raise
