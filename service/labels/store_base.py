"""What the stores over a :class:`~spectator.service.labels.label_store.LabelStore`'s database
share: a list of writes in one transaction (:func:`write_each`), a read (:func:`read`), and
counting rows by key (:func:`tally`).

Both turn a database failure into
:class:`~spectator.service.labels.label_store.LabelStoreUnavailableError` (nothing stored).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

from sqlalchemy import Connection
from sqlalchemy.exc import SQLAlchemyError

from spectator.service.labels.label_store import LabelStore

__all__ = ["read", "tally", "write_each"]

T = TypeVar("T")
W = TypeVar("W")
R = TypeVar("R")
K = TypeVar("K", str, int)


def write_each(
    labels: LabelStore, writes: Sequence[W], one: Callable[[Connection, W, float], R]
) -> list[R]:
    """``one(conn, write, now)`` for every write, in one transaction of ``labels``' database;
    their answers, in order (none for no writes: the database is not asked).

    Raises:
        LabelStoreUnavailableError: the database failed (nothing was stored).
    """
    if not writes:
        return []
    labels.ensure_schema()
    now = labels.clock()
    try:
        with labels.begin_write() as conn:
            return [one(conn, w, now) for w in writes]
    except SQLAlchemyError as exc:
        raise labels.unavailable(exc) from None


def read(labels: LabelStore, query: Callable[[Connection], T]) -> T:
    """``query(conn)`` on a connection to ``labels``' database.

    Raises:
        LabelStoreUnavailableError: the database failed.
    """
    labels.ensure_schema()
    try:
        with labels.engine.connect() as conn:
            return query(conn)
    except SQLAlchemyError as exc:
        raise labels.unavailable(exc) from None


def tally(counts: dict[K, int], key: K, n: int) -> None:
    """Adds ``n`` to ``counts[key]``."""
    counts[key] = counts.get(key, 0) + n
