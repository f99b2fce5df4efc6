"""The in-memory session store (the default): one process, nothing survives a restart.

Holds :class:`MemorySessionStore`. Records sit in an ``OrderedDict`` in the order they were
last touched; every touch sets ``expires_at = now + ttl`` with one ttl, so that order is also
the expiry order and a sweep pops expired sessions off the front in O(expired). Expired ids
are remembered (``expired_memory_s``, at most ``max_sessions`` of them) to answer 410. A
recorded session that expires leaves its record and observations for :meth:`ended`.

The byte budget (``max_bytes``) is counted exactly as
:func:`~spectator.service.session_record.footprint` defines it, in one running total: a
create adds the session's footprint, an advance the difference it makes (a longer answer,
appended observations), and a delete, an expiry or :meth:`ended` (for the recorded sessions
the sweep hands on) take it back. A write that would pass the budget first sweeps expired
sessions, then raises :class:`SessionBudgetError` if it still does not fit.

Every method completes without awaiting, so on one event loop each is atomic;
``advance`` still checks ``t``, because a request may await (the micro-batcher) between
its read and its write.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Sequence

from spectator.service.session_record import SessionRecord, footprint
from spectator.service.session_store import (
    SessionBudgetError,
    SessionLimitError,
    SessionMissingError,
    SessionStoreError,
)
from spectator.service.settings import Settings

__all__ = ["MemorySessionStore"]


class MemorySessionStore:
    """Sessions in this process's memory."""

    kind = "memory"

    def __init__(
        self,
        *,
        max_sessions: int,
        expired_memory_s: float,
        max_bytes: int | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.max_sessions = max_sessions
        self.expired_memory_s = expired_memory_s
        self.max_bytes = max_bytes  # None: no byte budget
        self.clock = clock
        self._bytes = 0  # Σ footprint of live sessions and of those waiting in _ended
        self._live: OrderedDict[str, SessionRecord] = OrderedDict()
        self._expired: OrderedDict[str, float] = OrderedDict()  # id → when it expired
        self._recorded: dict[str, bytearray] = {}
        self._ended: list[tuple[SessionRecord, bytes]] = []  # expired recorded sessions

    @classmethod
    def from_settings(
        cls, settings: Settings, clock: Callable[[], float] = time.time
    ) -> MemorySessionStore:
        return cls(
            max_sessions=settings.max_sessions,
            expired_memory_s=settings.expired_memory_s,
            max_bytes=settings.max_session_bytes,
            clock=clock,
        )

    def _budget_refuses(self, needed: int) -> SessionBudgetError | None:
        """None if ``needed`` more bytes fit in the budget (after a sweep, if they did not)."""
        if self.max_bytes is None or needed <= 0 or self._bytes + needed <= self.max_bytes:
            return None
        self._sweep()
        if self._bytes + needed <= self.max_bytes:
            return None
        oldest = next(iter(self._live.values()), None)
        retry = oldest.expires_at - self.clock() if oldest is not None else 1.0
        return SessionBudgetError(self.max_bytes, self._bytes, retry)

    async def create(self, rec: SessionRecord) -> None:
        if len(self._live) >= self.max_sessions:
            self._sweep()
            if len(self._live) >= self.max_sessions:
                oldest = next(iter(self._live.values()))
                raise SessionLimitError(self.max_sessions, oldest.expires_at - self.clock())
        charge = footprint(rec)
        refused = self._budget_refuses(charge)
        if refused is not None:
            raise refused
        self._live[rec.session_id] = rec
        self._bytes += charge
        if rec.record:
            self._recorded[rec.session_id] = bytearray()

    def _lookup(self, session_id: str) -> SessionRecord | SessionMissingError:
        rec = self._live.get(session_id)
        if rec is None:
            return SessionMissingError(session_id, expired=session_id in self._expired)
        if rec.expires_at <= self.clock():
            self._expire(session_id, rec.expires_at)
            return SessionMissingError(session_id, expired=True)
        return rec

    def peek(self, session_id: str) -> SessionRecord | None:
        rec = self._live.get(session_id)
        if rec is None or rec.expires_at <= self.clock():
            return None
        return rec

    def peek_many(self, session_ids: Sequence[str]) -> list[SessionRecord | None]:
        now = self.clock()
        return [
            rec if rec is not None and rec.expires_at > now else None
            for rec in map(self._live.get, session_ids)
        ]

    async def get(self, session_id: str) -> SessionRecord:
        found = self._lookup(session_id)
        if isinstance(found, SessionMissingError):
            raise found
        return found

    async def get_many(
        self, session_ids: Sequence[str]
    ) -> list[SessionRecord | SessionMissingError]:
        return [self._lookup(s) for s in session_ids]

    def _advance(
        self, rec: SessionRecord, expected_t: int, observations: bytes | None
    ) -> bool | SessionMissingError | SessionBudgetError:
        current = self._lookup(rec.session_id)
        if isinstance(current, SessionMissingError):
            return current
        if current.t != expected_t:
            return False
        appended = len(observations) if observations and rec.record else 0
        if rec.model == current.model:  # always (a session keeps its model): the short sum
            grown = len(rec.state) - len(current.state) + appended
            grown += len(rec.last_answer) - len(current.last_answer)
        else:
            grown = footprint(rec) - footprint(current) + appended
        refused = self._budget_refuses(grown)
        if refused is not None:
            return refused
        self._live[rec.session_id] = rec
        self._live.move_to_end(rec.session_id)
        self._bytes += grown
        if appended and observations:
            self._recorded.setdefault(rec.session_id, bytearray()).extend(observations)
        return True

    async def advance(
        self, rec: SessionRecord, expected_t: int, observations: bytes | None = None
    ) -> bool:
        done = self._advance(rec, expected_t, observations)
        if isinstance(done, SessionStoreError):
            raise done
        return done

    async def advance_many(
        self,
        recs: Sequence[SessionRecord],
        expected_ts: Sequence[int],
        observations: Sequence[bytes | None],
    ) -> list[bool | SessionMissingError]:
        out: list[bool | SessionMissingError] = []
        live = self._live
        get, to_end, append = live.get, live.move_to_end, out.append
        now = self.clock()
        limit = self.max_bytes
        for r, t, o in zip(recs, expected_ts, observations, strict=True):
            session_id = r.session_id
            current = get(session_id)
            if (
                current is None
                or current.expires_at <= now
                or (o and r.record)
                or r.model != current.model
            ):
                done = self._advance(r, t, o)
                # Refused by the budget: False, so the caller steps it alone (see the protocol).
                append(False if isinstance(done, SessionBudgetError) else done)
                continue
            # _advance's steps, for a live session that records nothing this step
            if current.t != t:
                append(False)
                continue
            grown = len(r.state) - len(current.state) + len(r.last_answer)
            grown -= len(current.last_answer)
            if grown:  # (a step the size of the one before, the usual one, grows nothing)
                if limit is not None and grown > 0 and self._bytes + grown > limit:
                    done = self._advance(r, t, o)  # sweeps, then fits or is refused
                    append(False if isinstance(done, SessionBudgetError) else done)
                    continue
                self._bytes += grown
            live[session_id] = r
            to_end(session_id)
            append(True)
        return out

    async def delete(self, session_id: str) -> SessionRecord:
        return (await self.take(session_id))[0]

    async def take(self, session_id: str) -> tuple[SessionRecord, bytes]:
        found = self._lookup(session_id)
        if isinstance(found, SessionMissingError):
            raise found
        del self._live[session_id]
        recorded = bytes(self._recorded.pop(session_id, b""))
        self._bytes -= footprint(found, len(recorded))
        return found, recorded

    async def ended(self) -> list[tuple[SessionRecord, bytes]]:
        ended, self._ended = self._ended, []
        # Handed on: the caller holds them now (the episode intake stores them).
        self._bytes -= sum(footprint(rec, len(obs)) for rec, obs in ended)
        return ended

    async def recorded(self, session_id: str) -> bytes:
        await self.get(session_id)
        return bytes(self._recorded.get(session_id, b""))

    async def count(self) -> int:
        return len(self._live)

    async def used_bytes(self) -> int:
        return self._bytes

    async def sweep(self) -> int:
        return self._sweep()

    def _sweep(self) -> int:
        now = self.clock()
        expired = 0
        while self._live:
            session_id, rec = next(iter(self._live.items()))
            if rec.expires_at > now:
                break
            self._expire(session_id, rec.expires_at)
            expired += 1
        horizon = now - self.expired_memory_s
        forgotten = 0
        while self._expired:
            session_id, when = next(iter(self._expired.items()))
            if when > horizon and len(self._expired) <= self.max_sessions:
                break
            del self._expired[session_id]
            forgotten += 1
        # A dict never shrinks as keys go: after most of one went, copy what is left, so
        # that the table of a burst of sessions is given back (tests/service/
        # test_service_mass_expiry.py measured 0.7 MiB kept of 4 MiB for 10,000 sessions).
        if expired and expired >= len(self._live):
            self._live = OrderedDict(self._live)
            self._recorded = dict(self._recorded)
        if forgotten and forgotten >= len(self._expired):
            self._expired = OrderedDict(self._expired)
        return expired

    def _expire(self, session_id: str, when: float) -> None:
        rec = self._live.pop(session_id, None)
        recorded = self._recorded.pop(session_id, None)
        if rec is not None and rec.record and rec.t > 0:
            # Still held, so still counted, until ended() hands it on.
            self._ended.append((rec, bytes(recorded or b"")))
        elif rec is not None:
            self._bytes -= footprint(rec, len(recorded or b""))
        if self.expired_memory_s > 0:
            self._expired[session_id] = when

    async def ping(self) -> None:
        return None

    async def close(self) -> None:
        self._live.clear()
        self._expired.clear()
        self._recorded.clear()
        self._ended.clear()
        self._bytes = 0
