"""The Redis session store: sessions shared by every worker and host, surviving restarts.

Holds :class:`RedisSessionStore`. Keys, under a configurable prefix P (``spectator:``)::

    P s:<id>     hash {t: "<next index>", rec: <packed SessionRecord>, n: <bytes recorded>},
                 PEXPIRE = ttl
    P o:<id>     a recorded session's observations: a list of float32 chunks, one per request
                 (not one string grown by APPEND, which Redis over-allocates up to 2.5 times)
    P active     sorted set id → expires_at (ms): counts live sessions for the limit, and
                 remembers expired ones (410, not 404) until expired_memory_s has passed
    P bytes      the byte budget's count: the sum of P charges
    P charges    hash id → the bytes a session counts (footprint: packed record, recorded
                 observations, overhead)
    P charged    sorted set id → expires_at (ms) of each session holding a charge, so that
                 the charges of expired sessions are found and taken back (reclaimed)
    P versions   hash name@version → content hash it was first served with, never expires
                 (:mod:`spectator.service.version_pins`)

Each state change is one Lua script, so it is atomic on the server: ``create`` checks the
limit and writes; ``advance`` compares ``t`` and writes (the check-and-set that lets two
workers race on one session safely); ``delete`` reads and removes. Scripts are sent by
SHA (EVALSHA) and reloaded if the server forgot them (a restart or SCRIPT FLUSH).

A step is one script call, not a read and a write: the store keeps a copy of the records
this process last read or wrote (:meth:`RedisSessionStore.peek`, at most
:data:`_COPIES` of them, the least recently used dropped first), and a step that advances
the copy computes from it and sends only ``advance``, whose check-and-set on ``t`` is the
confirmation (a session's record at a given ``t`` is the one write that advanced it
there). A copy that another worker overtook fails the check (answer 0), is dropped, and the
step reads and tries again; a session Redis expired or another worker deleted answers -1.
A vector step whose items all advance their copies is likewise one ``advance_many`` call
per model version in the request, without ``get_many``. Those scripts and the record reads
go over :class:`~spectator.service.redis_wire.RedisWire` (one pipelined connection per
worker, RESP written directly and parsed by hiredis: a third of redis-py's cost per call);
everything else, and every call with TLS, goes through redis-py's pool.

The byte budget is shared by every worker (one count in Redis) and kept by the same scripts:
``create`` and ``advance`` refuse a write that would take the count past the budget, after
reclaiming the charges of sessions whose expiry has passed; ``delete`` gives a session's charge
back; :meth:`RedisSessionStore.sweep` reclaims what expired since the last sweep.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import redis.asyncio as aioredis
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import NoScriptError, RedisError, ResponseError
from redis.exceptions import TimeoutError as RedisTimeoutError

from spectator.service.redis_scripts import (
    ADVANCE,
    ADVANCE_MANY,
    CREATE,
    DELETE,
    GET_MANY,
    RECLAIM,
    RECORDED,
)
from spectator.service.redis_wire import RedisWire, WireReplyError, WireUnavailableError
from spectator.service.session_record import SESSION_OVERHEAD_BYTES, SessionRecord, pack, unpack
from spectator.service.session_store import (
    SessionBudgetError,
    SessionLimitError,
    SessionMissingError,
    StoreUnavailableError,
)
from spectator.service.settings import Settings
from spectator.service.version_pins import RedisVersionPins

__all__ = ["RedisSessionStore"]

log = logging.getLogger(__name__)

_POOL_WAIT_S = 5.0  # the longest a request waits for a free Redis connection
_RECLAIM_BATCH = 1000  # expired charges taken back per RECLAIM call (one sweep loops)
#: The budget when none is given: more than any Redis holds.
_NO_BUDGET = 1 << 50
#: Records this process keeps a copy of (:meth:`RedisSessionStore.peek`): about 0.5 KiB each.
_COPIES = 16_384


def _as_bytes(value: bytes | str) -> bytes:
    # The client is built with decode_responses=False, so replies are bytes.
    return value if isinstance(value, bytes) else value.encode()


def _unavailable(exc: Exception) -> StoreUnavailableError:
    return StoreUnavailableError(f"Redis does not answer: {exc}")


class RedisSessionStore:
    """Sessions in Redis; one client (connection pool) per worker process."""

    kind = "redis"

    def __init__(
        self,
        client: aioredis.Redis,
        *,
        prefix: str,
        ttl_s: float,
        max_sessions: int,
        expired_memory_s: float,
        max_bytes: int | None = None,
        clock: Callable[[], float] = time.time,
        wire: RedisWire | None = None,
    ) -> None:
        self._redis = client
        self._wire = wire  # the scripts and reads of a step; None: all through redis-py
        self.prefix = prefix
        self.ttl_ms = max(int(ttl_s * 1000), 1)
        self.max_sessions = max_sessions
        self.expired_memory_ms = int(expired_memory_s * 1000)
        self.max_bytes = max_bytes  # None: no byte budget
        self._byte_limit = _NO_BUDGET if max_bytes is None else max_bytes
        self.clock = clock
        self._active = f"{prefix}active"
        self._budget_keys = [f"{prefix}bytes", f"{prefix}charges", f"{prefix}charged"]
        self._scripts = {
            "create": CREATE,
            "advance": ADVANCE,
            "delete": DELETE,
            "get_many": GET_MANY,
            "advance_many": ADVANCE_MANY,
            "reclaim": RECLAIM,
            "recorded": RECORDED,
        }
        self._shas: dict[str, str] = {}
        self._copies: dict[str, SessionRecord] = {}  # least recently kept first
        self.version_pins = RedisVersionPins(client, prefix)  # P versions: name@version → hash

    @classmethod
    def from_settings(
        cls, settings: Settings, clock: Callable[[], float] = time.time
    ) -> RedisSessionStore:
        # A blocking pool: a request beyond max_connections waits for a connection to come
        # free. redis-py's default pool raises "Too many connections" instead, which turned
        # a burst of 100+ concurrent requests on one worker into 503s (found by
        # tests/service/test_service_mass_expiry.py).
        pool = aioredis.BlockingConnectionPool.from_url(
            settings.session_store,
            max_connections=settings.redis_max_connections,
            timeout=_POOL_WAIT_S,
            decode_responses=False,
            socket_timeout=5.0,
            socket_connect_timeout=2.0,
        )
        client = aioredis.Redis.from_pool(pool)
        wire = RedisWire.from_url(settings.session_store, timeout_s=5.0, connect_timeout_s=2.0)
        return cls(
            client,
            prefix=settings.redis_prefix,
            ttl_s=settings.session_ttl_s,
            max_sessions=settings.max_sessions,
            expired_memory_s=settings.expired_memory_s,
            max_bytes=settings.max_session_bytes,
            clock=clock,
            wire=wire,
        )

    # -- keys and scripts ---------------------------------------------------------------------
    def _keys(self, session_id: str) -> list[str]:
        return [f"{self.prefix}s:{session_id}", self._active, f"{self.prefix}o:{session_id}"]

    def _all_keys(self, session_id: str) -> list[str]:
        """A session's keys, then the byte budget's."""
        return [*self._keys(session_id), *self._budget_keys]

    def _now_ms(self) -> int:
        return int(self.clock() * 1000)

    async def _load_scripts(self) -> None:
        for name, source in self._scripts.items():
            self._shas[name] = str(await self._redis.script_load(source))

    async def _eval(self, name: str, keys: list[str], args: list[Any]) -> Any:
        try:
            if name not in self._shas:
                await self._load_scripts()
            if self._wire is not None:
                return await self._wire_eval(name, keys, args)
            try:
                return await self._redis.evalsha(self._shas[name], len(keys), *keys, *args)
            except NoScriptError:
                await self._load_scripts()
                return await self._redis.evalsha(self._shas[name], len(keys), *keys, *args)
        except (RedisConnectionError, RedisTimeoutError, WireUnavailableError) as exc:
            raise _unavailable(exc) from exc

    async def _wire_eval(self, name: str, keys: list[str], args: list[Any]) -> Any:
        assert self._wire is not None
        for attempt in range(2):
            try:
                return await self._wire.call("EVALSHA", self._shas[name], len(keys), *keys, *args)
            except WireReplyError as exc:
                if attempt or not str(exc).startswith("NOSCRIPT"):
                    raise ResponseError(str(exc)) from None
                await self._load_scripts()  # the server forgot them (a restart, SCRIPT FLUSH)
        raise AssertionError("unreachable")

    async def _hget(self, key: str, field: str) -> Any:
        try:
            if self._wire is not None:
                return await self._wire.call("HGET", key, field)
            return await self._redis.hget(key, field)
        except (RedisConnectionError, RedisTimeoutError, WireUnavailableError) as exc:
            raise _unavailable(exc) from exc

    async def _was_expired(self, session_id: str) -> bool:
        try:
            return await self._redis.zscore(self._active, session_id) is not None
        except (RedisConnectionError, RedisTimeoutError) as exc:
            raise _unavailable(exc) from exc

    # -- copies of records (peek) ------------------------------------------------------------
    def _keep(self, rec: SessionRecord) -> None:
        copies = self._copies
        copies.pop(rec.session_id, None)
        copies[rec.session_id] = rec
        if len(copies) > _COPIES:
            del copies[next(iter(copies))]

    def _drop(self, session_id: str) -> None:
        self._copies.pop(session_id, None)

    def peek(self, session_id: str) -> SessionRecord | None:
        rec = self._copies.get(session_id)
        if rec is None or rec.expires_at <= self.clock():
            return None
        return rec

    def peek_many(self, session_ids: Sequence[str]) -> list[SessionRecord | None]:
        now = self.clock()
        return [
            rec if rec is not None and rec.expires_at > now else None
            for rec in map(self._copies.get, session_ids)
        ]

    # -- the protocol -----------------------------------------------------------------------
    async def _budget_error(self, oldest_ms: float | None = None) -> SessionBudgetError:
        """The refusal, with the count now and when the oldest charged session expires."""
        try:
            used = int(await self._redis.get(self._budget_keys[0]) or 0)
            if oldest_ms is None:
                first = await self._redis.zrange(self._budget_keys[2], 0, 0, withscores=True)
                oldest_ms = float(first[0][1]) if first else None
        except (RedisConnectionError, RedisTimeoutError) as exc:
            raise _unavailable(exc) from exc
        now = self._now_ms()
        retry = (oldest_ms - now) / 1000 if oldest_ms is not None else 1.0
        return SessionBudgetError(self._byte_limit, used, retry)

    async def create(self, rec: SessionRecord) -> None:
        now = self._now_ms()
        status, score = await self._eval(
            "create",
            self._all_keys(rec.session_id),
            [
                now,
                now - self.expired_memory_ms,
                self.max_sessions,
                rec.t,
                pack(rec),
                self.ttl_ms,
                int(rec.expires_at * 1000),
                rec.session_id,
                self._byte_limit,
                SESSION_OVERHEAD_BYTES,
            ],
        )
        if int(status) == 0:
            raise SessionLimitError(self.max_sessions, (float(score) - now) / 1000)
        if int(status) == -2:
            raise await self._budget_error(float(score))
        if int(status) < 0:
            raise RuntimeError(f"session id collision: {rec.session_id}")
        self._keep(rec)

    async def get(self, session_id: str) -> SessionRecord:
        blob = await self._hget(self._keys(session_id)[0], "rec")
        if blob is None:
            self._drop(session_id)
            raise SessionMissingError(session_id, expired=await self._was_expired(session_id))
        rec = unpack(session_id, _as_bytes(blob))
        self._keep(rec)
        return rec

    async def get_many(
        self, session_ids: Sequence[str]
    ) -> list[SessionRecord | SessionMissingError]:
        if not session_ids:
            return []
        keys = [self._active, *(self._keys(s)[0] for s in session_ids)]
        replies = await self._eval("get_many", keys, list(session_ids))
        out: list[SessionRecord | SessionMissingError] = []
        for session_id, reply in zip(session_ids, replies, strict=True):
            if isinstance(reply, bytes | str):
                rec = unpack(session_id, _as_bytes(reply))
                self._keep(rec)
                out.append(rec)
            else:
                self._drop(session_id)
                out.append(SessionMissingError(session_id, expired=int(reply) == 0))
        return out

    def _advance_args(self, rec: SessionRecord, expected_t: int, obs: bytes | None) -> list[Any]:
        return [
            expected_t,
            rec.t,
            pack(rec),
            self.ttl_ms,
            int(rec.expires_at * 1000),
            rec.session_id,
            obs if obs and rec.record else b"",
        ]

    async def advance(
        self, rec: SessionRecord, expected_t: int, observations: bytes | None = None
    ) -> bool:
        args = self._advance_args(rec, expected_t, observations)
        args += [self._byte_limit, SESSION_OVERHEAD_BYTES, self._now_ms()]
        try:
            status = int(await self._eval("advance", self._all_keys(rec.session_id), args))
        except StoreUnavailableError:
            self._drop(rec.session_id)  # whether it was written is not known
            raise
        if status == 1:
            self._keep(rec)
            return True
        if status == -2:
            raise await self._budget_error()
        self._drop(rec.session_id)
        if status < 0:
            raise SessionMissingError(
                rec.session_id, expired=await self._was_expired(rec.session_id)
            )
        return False

    async def advance_many(
        self,
        recs: Sequence[SessionRecord],
        expected_ts: Sequence[int],
        observations: Sequence[bytes | None],
    ) -> list[bool | SessionMissingError]:
        if not recs:
            return []
        keys = [self._active, *self._budget_keys]
        args: list[Any] = [self.ttl_ms, self._byte_limit, SESSION_OVERHEAD_BYTES, self._now_ms()]
        prefix = self.prefix
        for rec, expected_t, obs in zip(recs, expected_ts, observations, strict=True):
            session_id = rec.session_id
            keys += (f"{prefix}s:{session_id}", f"{prefix}o:{session_id}")  # as _keys names them
            args += (
                expected_t,
                rec.t,
                pack(rec),
                int(rec.expires_at * 1000),
                session_id,
                obs if obs and rec.record else b"",
            )
        try:
            replies = await self._eval("advance_many", keys, args)
        except StoreUnavailableError:
            for rec in recs:
                self._drop(rec.session_id)
            raise
        out: list[bool | SessionMissingError] = []
        for rec, reply in zip(recs, replies, strict=True):
            status = int(reply)
            if status == 1:
                self._keep(rec)
                out.append(True)
            elif status == -1:
                self._drop(rec.session_id)
                expired = await self._was_expired(rec.session_id)
                out.append(SessionMissingError(rec.session_id, expired=expired))
            else:
                # -2 (the byte budget refused it) is False too: see the protocol.
                if status == 0:
                    self._drop(rec.session_id)
                out.append(False)
        return out

    async def delete(self, session_id: str) -> SessionRecord:
        return (await self.take(session_id))[0]

    async def take(self, session_id: str) -> tuple[SessionRecord, bytes]:
        self._drop(session_id)
        result = await self._eval("delete", self._all_keys(session_id), [session_id])
        if int(result[0]) != 1:
            raise SessionMissingError(session_id, expired=int(result[0]) == 0)
        rec = unpack(session_id, _as_bytes(result[1]))
        return rec, _as_bytes(result[2]) if len(result) > 2 else b""

    async def ended(self) -> list[tuple[SessionRecord, bytes]]:
        """None: Redis expires a session's keys itself, recorded observations included."""
        return []

    async def recorded(self, session_id: str) -> bytes:
        await self.get(session_id)
        return _as_bytes(await self._eval("recorded", [self._keys(session_id)[2]], []))

    async def count(self) -> int:
        try:
            return int(await self._redis.zcount(self._active, f"({self._now_ms()}", "+inf"))
        except (RedisConnectionError, RedisTimeoutError) as exc:
            raise _unavailable(exc) from exc

    async def used_bytes(self) -> int:
        try:
            return int(await self._redis.get(self._budget_keys[0]) or 0)
        except (RedisConnectionError, RedisTimeoutError) as exc:
            raise _unavailable(exc) from exc

    async def sweep(self) -> int:
        """Redis expires sessions itself; this forgets old expired ids and takes back the
        byte charges of the sessions that expired."""
        now = self._now_ms()
        try:
            forget = now - self.expired_memory_ms
            await self._redis.zremrangebyscore(self._active, "-inf", f"({forget}")
        except (RedisConnectionError, RedisTimeoutError) as exc:
            raise _unavailable(exc) from exc
        while int(await self._eval("reclaim", self._budget_keys, [now, _RECLAIM_BATCH])) == (
            _RECLAIM_BATCH
        ):
            pass
        return 0

    async def ping(self) -> None:
        try:
            await self._redis.ping()
        except (RedisError, OSError) as exc:
            raise _unavailable(exc) from exc

    async def close(self) -> None:
        self._copies.clear()
        if self._wire is not None:
            self._wire.close()
        await self._redis.aclose()
