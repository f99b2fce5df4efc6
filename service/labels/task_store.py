"""User tasks in the label database: :class:`TaskStore` (the ``TASKS`` table), and a task's spec.

A task is data: a name, the length D of one observation, optional names for the D
features and an optional description (:class:`TaskDef`). Built-in tasks
(``spectator.tasks.registry.TASKS``) are the library's and never stored here; user tasks are
rows of ``spectator_tasks``, in the database and on the engine of the
:class:`~spectator.service.labels.label_store.LabelStore`.

A spec never changes once stored: ``create`` with the same spec is a repeat (stored once),
with another spec a :class:`TaskConflictError`. The name is the primary key, so a race
between two creators is decided by the database (``INSERT … ON CONFLICT DO NOTHING``, then
the stored row is compared by its digest).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, select
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import TASKS
from spectator.service.labels.label_store import (
    LabelStore,
    LabelStoreError,
    LabelStoreUnavailableError,
)

__all__ = ["StoredTask", "TaskConflictError", "TaskDef", "TaskStore", "insert_new", "task_digest"]


@dataclass(frozen=True)
class TaskDef:
    """What a task is: its name, D, the D feature names (or None) and a description."""

    name: str
    obs_dim: int
    obs_names: tuple[str, ...] | None = None
    description: str | None = None


@dataclass(frozen=True)
class StoredTask:
    """A user task's row."""

    spec: TaskDef
    digest: str
    created_at: float


class TaskConflictError(LabelStoreError):
    """The name is stored with another spec (``existing``)."""

    def __init__(self, existing: StoredTask) -> None:
        super().__init__(existing.spec.name)
        self.existing = existing


def task_digest(spec: TaskDef) -> str:
    """sha256 (hex) of a spec: two creations are the same task exactly when it is."""
    names = list(spec.obs_names) if spec.obs_names is not None else None
    text = json.dumps(
        ["spectator-task-v1", spec.name, spec.obs_dim, names, spec.description],
        separators=(",", ":"),
        ensure_ascii=False,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def insert_new(conn: Connection, table: Any, values: dict[str, Any], key: str) -> bool:
    """Inserts ``values`` unless a row with the same ``key`` exists; whether it inserted."""
    make = postgresql_insert if conn.dialect.name == "postgresql" else sqlite_insert
    stmt = (
        make(table)
        .values(**values)
        .on_conflict_do_nothing(index_elements=[key])
        .returning(table.c[key])
    )
    return conn.execute(stmt).first() is not None


def _stored(row: Any) -> StoredTask:
    names = json.loads(row.obs_names) if row.obs_names is not None else None
    return StoredTask(
        spec=TaskDef(
            name=row.name,
            obs_dim=int(row.obs_dim),
            obs_names=tuple(str(n) for n in names) if names is not None else None,
            description=row.description,
        ),
        digest=row.digest,
        created_at=float(row.created_at),
    )


class TaskStore:
    """User tasks, in the database of ``labels`` (synchronous, thread-safe, like it)."""

    def __init__(self, labels: LabelStore) -> None:
        self.labels = labels

    def create(self, spec: TaskDef) -> tuple[StoredTask, bool]:
        """Stores ``spec``; the stored task and whether this call stored it.

        Raises:
            TaskConflictError: the name is stored with another spec.
            LabelStoreUnavailableError: the database failed.
        """
        self.labels.ensure_schema()
        digest = task_digest(spec)
        now = self.labels.clock()
        values = {
            "name": spec.name,
            "obs_dim": spec.obs_dim,
            "obs_names": json.dumps(list(spec.obs_names)) if spec.obs_names is not None else None,
            "description": spec.description,
            "digest": digest,
            "created_at": now,
        }
        try:
            with self.labels.begin_write() as conn:
                if insert_new(conn, TASKS, values, "name"):
                    return StoredTask(spec, digest, now), True
                row = conn.execute(select(TASKS).where(TASKS.c.name == spec.name)).first()
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
        if row is None:
            raise LabelStoreUnavailableError(f"the database refused task {spec.name} silently")
        existing = _stored(row)
        if existing.digest != digest:
            raise TaskConflictError(existing)
        return existing, False

    def get(self, name: str) -> StoredTask | None:
        """The user task called ``name``, or None."""
        self.labels.ensure_schema()
        try:
            with self.labels.engine.connect() as conn:
                row = conn.execute(select(TASKS).where(TASKS.c.name == name)).first()
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
        return None if row is None else _stored(row)

    def all(self) -> list[StoredTask]:
        """Every user task, by name."""
        self.labels.ensure_schema()
        try:
            with self.labels.engine.connect() as conn:
                rows = conn.execute(select(TASKS).order_by(TASKS.c.name)).all()
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
        return [_stored(row) for row in rows]
