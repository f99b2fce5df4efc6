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
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.pool import StaticPool

__all__ = [
    "DEFAULT_URL",
    "LabelDatabaseMissingError",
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


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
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
