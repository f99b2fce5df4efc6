"""Where labels live: :class:`LabelStore` (SQLAlchemy; SQLite file or PostgreSQL), its errors.

Every method is synchronous and safe to call from several threads; the routes run them in
worker threads (``asyncio.to_thread``), so a commit's fsync never blocks the event loop
that answers steps. The table is created on first use, so a server whose label store is
down (or was never used) still serves rewards; label calls then answer 503.

Idempotency: ``add`` inserts the row in one transaction, and the unique ``episode_id``
decides races. A second submission of an episode id returns the stored row when its
content digest is the same (a retry), and raises :class:`LabelConflictError` when it is
not. A row is written whole or not at all (one INSERT, one commit), so a server killed at
any moment leaves no half label behind.

Exceptions:

    LabelStoreError
     ├── LabelConflictError           the episode id is stored with other content
     └── LabelStoreUnavailableError   the database cannot be reached or written
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, func, insert, select
from sqlalchemy.exc import IntegrityError, SQLAlchemyError

from spectator.labelstore import LABELS, make_engine, redact_url, sqlite_path
from spectator.labelstore.engine import create_schema

__all__ = [
    "LabelConflictError",
    "LabelStore",
    "LabelStoreError",
    "LabelStoreUnavailableError",
    "NewLabel",
    "StoredLabel",
]

log = logging.getLogger(__name__)


class LabelStoreError(Exception):
    """Base of the label store's errors."""


class LabelConflictError(LabelStoreError):
    """``episode_id`` is already stored with other content (``existing``)."""

    def __init__(self, existing: StoredLabel) -> None:
        super().__init__(existing.episode_id)
        self.existing = existing


class LabelStoreUnavailableError(LabelStoreError):
    """The database does not answer, or refused the write."""


@dataclass(frozen=True)
class NewLabel:
    """A validated label, ready to insert (``observations`` already encoded)."""

    episode_id: str
    model: str
    model_version: int
    source: str
    ret: float
    steps: int
    obs_dim: int
    observations: bytes
    digest: str
    session_id: str | None = None


@dataclass(frozen=True)
class StoredLabel:
    """A stored row without its observations."""

    label_id: int
    episode_id: str
    model: str
    model_version: int
    source: str
    ret: float
    steps: int
    obs_dim: int
    digest: str
    session_id: str | None
    created_at: float


_COLUMNS = (
    LABELS.c.id,
    LABELS.c.episode_id,
    LABELS.c.model,
    LABELS.c.model_version,
    LABELS.c.source,
    LABELS.c.return_value,
    LABELS.c.steps,
    LABELS.c.obs_dim,
    LABELS.c.digest,
    LABELS.c.session_id,
    LABELS.c.created_at,
)


def _stored(row: Any) -> StoredLabel:
    return StoredLabel(
        label_id=int(row.id),
        episode_id=row.episode_id,
        model=row.model,
        model_version=int(row.model_version),
        source=row.source,
        ret=float(row.return_value),
        steps=int(row.steps),
        obs_dim=int(row.obs_dim),
        digest=row.digest,
        session_id=row.session_id,
        created_at=float(row.created_at),
    )


class LabelStore:
    """Labels in the database at ``url`` (see :func:`spectator.labelstore.engine.make_engine`)."""

    def __init__(self, url: str, clock: Callable[[], float] = time.time) -> None:
        self.url = url
        self.clock = clock
        self.engine = make_engine(url)
        self.kind = self.engine.dialect.name  # "sqlite" or "postgresql"
        self._schema_ready = False
        self._schema_lock = threading.Lock()
        # SQLite has one writer at a time; queueing writers here, rather than in SQLite's
        # busy handler (which sleeps and retries), keeps a burst of labels in order and fast.
        self._write_lock = threading.Lock() if self.kind == "sqlite" else None

    def __repr__(self) -> str:
        return f"LabelStore({redact_url(self.url)!r})"

    def unavailable(self, exc: Exception) -> LabelStoreUnavailableError:
        """``exc`` (a database error) as :class:`LabelStoreUnavailableError`, logged."""
        return self._unavailable(exc)

    def _unavailable(self, exc: Exception) -> LabelStoreUnavailableError:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0][:300]
        log.warning("label store %s: %s", redact_url(self.url), reason)
        return LabelStoreUnavailableError(reason)

    def ensure_schema(self) -> None:
        """Creates the label database's tables if they are missing (once per process).

        Safe when several processes (``--workers N``) meet a fresh database at once:
        :func:`~spectator.labelstore.engine.create_schema` creates the tables under the
        database's lock, and treats a table another creator made first as success.
        """
        if self._schema_ready:
            return
        with self._schema_lock:
            if self._schema_ready:
                return
            try:
                path = sqlite_path(self.url)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                # This process's SQLite writers wait for the schema rather than for the database's
                # lock (create_schema holds it), so their busy timeout is not spent on it.
                lock = self._write_lock or contextlib.nullcontext()
                with lock:
                    create_schema(self.engine)
            except (SQLAlchemyError, OSError) as exc:
                raise self._unavailable(exc) from None
            self._schema_ready = True

    # -- writes -------------------------------------------------------------------------------
    def add(self, label: NewLabel) -> tuple[StoredLabel, bool]:
        """Stores ``label``; returns the stored row and whether this call stored it.

        Raises:
            LabelConflictError: its episode id is stored with another digest.
            LabelStoreUnavailableError: the database failed.
        """
        self.ensure_schema()
        now = self.clock()
        values = {
            "episode_id": label.episode_id,
            "model": label.model,
            "model_version": label.model_version,
            "source": label.source,
            "return_value": label.ret,
            "steps": label.steps,
            "obs_dim": label.obs_dim,
            "observations": label.observations,
            "digest": label.digest,
            "session_id": label.session_id,
            "created_at": now,
        }
        try:
            inserted = self._insert(values)
        except IntegrityError:
            inserted = None
        except SQLAlchemyError as exc:
            raise self._unavailable(exc) from None
        if inserted is not None:
            return (
                StoredLabel(
                    label_id=inserted,
                    episode_id=label.episode_id,
                    model=label.model,
                    model_version=label.model_version,
                    source=label.source,
                    ret=label.ret,
                    steps=label.steps,
                    obs_dim=label.obs_dim,
                    digest=label.digest,
                    session_id=label.session_id,
                    created_at=now,
                ),
                True,
            )
        existing = self.get(label.episode_id)
        if existing is None:
            # Not the episode id's unique index, then (labels are never deleted here).
            raise LabelStoreUnavailableError(
                f"the database refused label {label.episode_id} without holding another"
            )
        if existing.digest != label.digest:
            raise LabelConflictError(existing)
        return existing, False

    @contextlib.contextmanager
    def begin_write(self) -> Iterator[Connection]:
        """One write transaction, committed when the block ends (rolled back on an error).

        On SQLite it holds this process's write lock and starts with ``BEGIN IMMEDIATE``, so
        the transaction owns the database's write lock before its first read: a transaction
        that reads, then writes, never fails because another process wrote in between.
        Database errors are the caller's to turn into :meth:`unavailable`.
        """
        lock = self._write_lock if self._write_lock is not None else contextlib.nullcontext()
        with lock, self.engine.connect() as conn:
            if self.kind == "sqlite":
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.rollback()
                raise
            conn.commit()

    def _insert(self, values: dict[str, Any]) -> int | None:
        if self._write_lock is None:
            return self._insert_now(values)
        with self._write_lock:
            return self._insert_now(values)

    def _insert_now(self, values: dict[str, Any]) -> int | None:
        with self.engine.begin() as conn:
            result = conn.execute(insert(LABELS).values(**values))
            key = result.inserted_primary_key
        return None if key is None else int(key[0])

    # -- reads --------------------------------------------------------------------------------
    def get(self, episode_id: str) -> StoredLabel | None:
        """The stored label with this episode id, or None."""
        self.ensure_schema()
        try:
            with self.engine.connect() as conn:
                row = conn.execute(
                    select(*_COLUMNS).where(LABELS.c.episode_id == episode_id)
                ).first()
        except SQLAlchemyError as exc:
            raise self._unavailable(exc) from None
        return None if row is None else _stored(row)

    def stats(self, model: str | None = None) -> list[tuple[str, str, int, int]]:
        """``(model, source, labels, steps)`` per model and source, sorted."""
        self.ensure_schema()
        query = select(
            LABELS.c.model,
            LABELS.c.source,
            func.count(),
            func.coalesce(func.sum(LABELS.c.steps), 0),
        ).group_by(LABELS.c.model, LABELS.c.source)
        if model is not None:
            query = query.where(LABELS.c.model == model)
        try:
            with self.engine.connect() as conn:
                rows = conn.execute(query).all()
        except SQLAlchemyError as exc:
            raise self._unavailable(exc) from None
        return sorted((str(m), str(s), int(n), int(t)) for m, s, n, t in rows)

    def ping(self) -> None:
        """Raises :class:`LabelStoreUnavailableError` if the store cannot serve."""
        self.ensure_schema()
        try:
            with self.engine.connect() as conn:
                conn.execute(select(func.count()).select_from(LABELS).limit(1))
        except SQLAlchemyError as exc:
            raise self._unavailable(exc) from None

    def close(self) -> None:
        self.engine.dispose()
