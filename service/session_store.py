"""Where sessions live: the :class:`SessionStore` protocol and its errors.

Two stores implement it: :class:`spectator.service.memory_store.MemorySessionStore` (the
default; one process) and :class:`spectator.service.redis_store.RedisSessionStore` (shared by
workers and hosts, survives restarts); :func:`spectator.service.store_factory.open_store` opens
the one the settings name. Both give the same guarantees:

- ``advance`` is a check-and-set on ``t``: it writes only if the stored ``t`` still equals
  ``expected_t``, so two requests racing on one session (a client retry arriving at another
  worker) can never both advance it;
- a session idle for ``session_ttl_s`` expires; for ``expired_memory_s`` afterwards it is
  remembered as expired, so the client hears 410 (replay the episode), not 404;
- ``create`` refuses beyond ``max_sessions`` open sessions and says when the oldest one
  expires (the 429's ``Retry-After``);
- a byte budget (``max_session_bytes``) bounds what the sessions hold, recorded observations
  and stored answers included: ``create`` and ``advance`` refuse a write that would take the
  count past it (:class:`SessionBudgetError`, with the same retry time), and a session gives
  its bytes back when it is deleted or expires. A session counts
  :func:`~spectator.service.session_record.footprint` bytes: its packed record, its recorded
  observations and a fixed overhead for the store's bookkeeping;
- ``take`` removes a session and hands back what a ``record: true`` session recorded, in one
  step, so the episode it becomes holds exactly the steps taken;
- ``peek`` answers, without a round trip, the record as this process last saw it: the
  memory store's own record, the Redis store's copy of what it last read or wrote. A step
  that would advance that record computes from it and writes with ``advance``, whose
  check-and-set on ``t`` confirms it (a session's record at a given ``t`` is the one write
  that advanced it there, so a matching ``t`` is a matching record); anything else reads.

The in-memory store also keeps what recorded sessions held when they expire, until
``ended`` is asked (the sweep stores them as episodes); Redis drops an expired session's
keys by itself, observations included, so there a recorded session becomes an episode only
when it is deleted.

Exceptions:

    SessionStoreError
     ├── SessionMissingError          no such session (``expired`` says whether it timed out)
     ├── SessionLimitError            max_sessions open (``retry_after`` seconds)
     ├── SessionBudgetError           the byte budget is spent (``retry_after`` seconds)
     └── StoreUnavailableError        the backing server does not answer
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from spectator.service.session_record import SessionRecord

__all__ = [
    "SessionBudgetError",
    "SessionLimitError",
    "SessionMissingError",
    "SessionStore",
    "SessionStoreError",
    "StoreUnavailableError",
]


class SessionStoreError(Exception):
    """Base of the store's errors."""


class SessionMissingError(SessionStoreError):
    """No live session with this id; ``expired`` if it existed and timed out."""

    def __init__(self, session_id: str, *, expired: bool) -> None:
        super().__init__(session_id)
        self.session_id = session_id
        self.expired = expired


class SessionLimitError(SessionStoreError):
    """``limit`` sessions are open; the oldest expires in ``retry_after`` seconds."""

    def __init__(self, limit: int, retry_after: float) -> None:
        super().__init__(f"{limit} sessions open")
        self.limit = limit
        self.retry_after = retry_after


class SessionBudgetError(SessionStoreError):
    """The sessions hold ``used`` of the store's ``limit`` bytes, too many for one more write;
    the oldest session expires in ``retry_after`` seconds."""

    def __init__(self, limit: int, used: int, retry_after: float) -> None:
        super().__init__(f"{used} of {limit} session bytes in use")
        self.limit = limit
        self.used = used
        self.retry_after = retry_after


class StoreUnavailableError(SessionStoreError):
    """The backing server (Redis) cannot be reached."""


class SessionStore(Protocol):
    """Async access to session records; see the module docstring for the guarantees."""

    kind: str

    async def create(self, rec: SessionRecord) -> None:
        """Adds a new session; raises :class:`SessionLimitError` or :class:`SessionBudgetError`."""

    def peek(self, session_id: str) -> SessionRecord | None:
        """The record as this process last read or wrote it, if it still holds it and it has
        not expired by its ``expires_at``; else None. Without a round trip, and possibly
        overtaken (by another worker, with a shared store): only for a write whose
        check-and-set on ``t`` confirms it (:meth:`advance`), never as an answer by itself."""

    def peek_many(self, session_ids: Sequence[str]) -> list[SessionRecord | None]:
        """:meth:`peek` of each of ``session_ids``, in order, in one call."""

    async def get(self, session_id: str) -> SessionRecord:
        """The live record; raises :class:`SessionMissingError`."""

    async def get_many(
        self, session_ids: Sequence[str]
    ) -> list[SessionRecord | SessionMissingError]:
        """Records in order; a missing one is its :class:`SessionMissingError` (not raised)."""

    async def advance(
        self, rec: SessionRecord, expected_t: int, observations: bytes | None = None
    ) -> bool:
        """Writes ``rec`` if the stored t is ``expected_t``; appends ``observations`` for a
        recorded session. False if the session moved on; raises :class:`SessionMissingError`,
        or :class:`SessionBudgetError` when the write would take the byte count past the
        budget (nothing is written)."""

    async def advance_many(
        self,
        recs: Sequence[SessionRecord],
        expected_ts: Sequence[int],
        observations: Sequence[bytes | None],
    ) -> list[bool | SessionMissingError]:
        """``advance`` for many sessions in one round trip, each independently. An item the byte
        budget refuses is False, as if it had moved on (nothing is written): the caller steps
        it again alone, and that ``advance`` raises the :class:`SessionBudgetError`."""

    async def delete(self, session_id: str) -> SessionRecord:
        """Removes the session and returns its last record; raises :class:`SessionMissingError`."""

    async def take(self, session_id: str) -> tuple[SessionRecord, bytes]:
        """``delete``, also returning the recorded observations (empty if none), atomically."""

    async def ended(self) -> list[tuple[SessionRecord, bytes]]:
        """The recorded sessions (record, observations) that expired since the last call,
        for storing as episodes; a store that cannot tell (Redis) answers none."""

    async def recorded(self, session_id: str) -> bytes:
        """The float32 observations of a recorded session, in order (empty if none)."""

    async def count(self) -> int:
        """Live sessions."""

    async def used_bytes(self) -> int:
        """Bytes counted against the budget (sessions whose expiry has not yet been noticed
        included, until a sweep)."""

    async def sweep(self) -> int:
        """Drops expired sessions (and old memories of them); returns how many expired."""

    async def ping(self) -> None:
        """Raises :class:`StoreUnavailableError` if the store cannot serve."""

    async def close(self) -> None:
        """Releases connections."""
