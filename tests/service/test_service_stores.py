"""Both session stores give the same guarantees: check-and-set on t, expiry remembered as
410, the session limit with its retry time, delete, recording; and the packed record."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
from service_helpers import FakeClock

from spectator.service.memory_store import MemorySessionStore
from spectator.service.redis_store import RedisSessionStore
from spectator.service.session_record import SessionRecord, pack, pack_answer, pack_state, unpack
from spectator.service.session_store import SessionLimitError, SessionMissingError, SessionStore
from spectator.service.settings import Settings

TTL = 100.0


StoreFactory = Callable[[], SessionStore]


@pytest.fixture(params=["memory", "redis"])
def make_store(request: pytest.FixtureRequest, clock: FakeClock) -> StoreFactory:
    """Builds the store inside the test's event loop (a Redis client belongs to one loop)."""
    if request.param == "memory":
        return lambda: MemorySessionStore(max_sessions=3, expired_memory_s=50, clock=clock)
    settings = Settings(
        session_store=request.getfixturevalue("redis_url"),
        redis_prefix=request.getfixturevalue("redis_prefix"),
        session_ttl_s=TTL,
        max_sessions=3,
        expired_memory_s=50,
    )
    return lambda: RedisSessionStore.from_settings(settings, clock)


def record(clock: FakeClock, sid: str, *, t: int = 0, rec: bool = False) -> SessionRecord:
    now = clock()
    state = pack_state(np.float32([0.5, -0.5]), np.float32([1, 2]), np.float32(0))
    return SessionRecord(sid, "key-csc", 1, 2, t, state, 0.0, now, now + TTL, record=rec)


def moved(rec: SessionRecord, clock: FakeClock, n: int = 1) -> SessionRecord:
    return SessionRecord(
        rec.session_id,
        rec.model,
        rec.version,
        rec.hidden_size,
        rec.t + n,
        rec.state,
        rec.total + 1.5,
        rec.created_at,
        clock() + TTL,
        rec.record,
        rec.t,
        b"12345678",
        pack_answer(np.float32([1.5] * n), np.float32([[0.1, 0.2]] * n)),
    )


def run(make_store: StoreFactory, test: Callable[[SessionStore], Awaitable[None]]) -> None:
    async def go() -> None:
        store = make_store()
        try:
            await test(store)
        finally:
            await store.close()

    asyncio.run(go())


def test_check_and_set_on_t(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        rec = record(clock, "session-aaaa")
        await store.create(rec)
        got = await store.get("session-aaaa")
        assert got == rec
        step1 = moved(rec, clock)
        assert await store.advance(step1, expected_t=0) is True
        # A second writer that read t = 0 loses:
        assert await store.advance(moved(rec, clock), expected_t=0) is False
        assert (await store.get("session-aaaa")).t == 1
        assert await store.advance(moved(step1, clock, 3), expected_t=1) is True
        final = await store.get("session-aaaa")
        assert final.t == 4 and final.last_t == 1 and final.total == 3.0
        many = await store.get_many(["session-aaaa", "session-none"])
        assert isinstance(many[0], SessionRecord) and isinstance(many[1], SessionMissingError)
        results = await store.advance_many(
            [moved(final, clock), moved(final, clock)], [4, 3], [None, None]
        )
        assert results == [True, False]
        summary = await store.delete("session-aaaa")
        assert summary.t == 5
        with pytest.raises(SessionMissingError) as missing:
            await store.get("session-aaaa")
        assert not missing.value.expired

    run(make_store, go)


def test_expiry_is_remembered_then_forgotten(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        await store.create(record(clock, "session-bbbb"))
        clock.advance(TTL + 1)
        if isinstance(store, RedisSessionStore):
            # Redis expires keys on its own clock: force it for the test.
            await store._redis.delete(store._keys("session-bbbb")[0])
        with pytest.raises(SessionMissingError) as exc:
            await store.get("session-bbbb")
        assert exc.value.expired
        with pytest.raises(SessionMissingError) as exc:
            await store.advance(moved(record(clock, "session-bbbb"), clock), 0)
        assert exc.value.expired
        assert await store.count() == 0
        clock.advance(60)  # past expired_memory_s
        await store.sweep()
        with pytest.raises(SessionMissingError) as exc:
            await store.get("session-bbbb")
        assert not exc.value.expired

    run(make_store, go)


def test_the_limit_and_its_retry_time(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        for i in range(3):
            await store.create(record(clock, f"session-{i:04d}"))
            clock.advance(10)
        assert await store.count() == 3
        with pytest.raises(SessionLimitError) as exc:
            await store.create(record(clock, "session-more"))
        assert exc.value.retry_after == pytest.approx(TTL - 30, abs=0.01)
        await store.delete("session-0000")
        await store.create(record(clock, "session-more"))

    run(make_store, go)


def test_recorded_sessions_append_observations(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        rec = record(clock, "session-rrrr", rec=True)
        await store.create(rec)
        one = np.float32([[1, 2]]).tobytes()
        two = np.float32([[3, 4], [5, 6]]).tobytes()
        step1 = moved(rec, clock)
        await store.advance(step1, 0, one)
        await store.advance_many([moved(step1, clock, 2)], [1], [two])
        assert await store.recorded("session-rrrr") == one + two
        plain = record(clock, "session-pppp")
        await store.create(plain)
        await store.advance(moved(plain, clock), 0, one)
        assert await store.recorded("session-pppp") == b""

    run(make_store, go)


def test_the_packed_record_round_trips_and_is_small(clock: FakeClock) -> None:
    rec = moved(record(clock, "abcdefghijklmnopqrstuv", rec=True), clock, 2)
    blob = pack(rec)
    assert unpack(rec.session_id, blob) == rec
    assert len(blob) < 128
    fresh = record(clock, "x" * 22)
    assert unpack(fresh.session_id, pack(fresh)) == fresh
