"""The session stores' byte budget (``SPECTATOR_MAX_SESSION_BYTES``; hardening round 2, defect
5: the session limit alone did not bound memory, 89 KiB a recorded Lunar Lander session).

Both stores count each session's footprint (packed record with its stored answer, recorded
observations, a fixed overhead) exactly; a create or a step that would pass the budget is
refused whole (a 429 ``session-limit`` that names the budget), and deleted or expired sessions
give their bytes back, so new sessions and steps are accepted again.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_helpers import AppFactory, FakeClock

from spectator.service.memory_store import MemorySessionStore
from spectator.service.redis_store import RedisSessionStore
from spectator.service.session_record import (
    SESSION_OVERHEAD_BYTES,
    SessionRecord,
    footprint,
    pack,
    pack_answer,
    pack_state,
    packed_size,
)
from spectator.service.session_store import SessionBudgetError, SessionMissingError, SessionStore
from spectator.service.settings import Settings

TTL = 100.0
BUDGET = 20_000
OBS = bytes(4096)  # what one recorded request appends: 512 steps of a 2-d task

StoreFactory = Callable[[], SessionStore]


@pytest.fixture(params=["memory", "redis"])
def make_store(request: pytest.FixtureRequest, clock: FakeClock) -> StoreFactory:
    """A store with a budget of BUDGET bytes, built inside the test's event loop."""
    if request.param == "memory":
        return lambda: MemorySessionStore(
            max_sessions=100, expired_memory_s=50, max_bytes=BUDGET, clock=clock
        )
    settings = Settings(
        session_store=request.getfixturevalue("redis_url"),
        redis_prefix=request.getfixturevalue("redis_prefix"),
        session_ttl_s=TTL,
        max_sessions=100,
        expired_memory_s=50,
        max_session_bytes=BUDGET,
    )
    return lambda: RedisSessionStore.from_settings(settings, clock)


def run(make_store: StoreFactory, test: Callable[[SessionStore], Awaitable[None]]) -> None:
    async def go() -> None:
        store = make_store()
        try:
            await test(store)
        finally:
            await store.close()

    asyncio.run(go())


def new(clock: FakeClock, sid: str, *, rec: bool = True) -> SessionRecord:
    now = clock()
    state = pack_state(np.float32([0.5, -0.5]), np.float32([1, 2]), np.float32(0))
    return SessionRecord(sid, "key-csc", 1, 2, 0, state, 0.0, now, now + TTL, record=rec)


def stepped(r: SessionRecord, clock: FakeClock, n: int) -> SessionRecord:
    """``r`` after a request of n steps (its stored answer: n rewards and n · H hidden)."""
    answer = pack_answer(np.float32([1.0] * n), np.float32([[0.1, 0.2]] * n))
    return SessionRecord(
        r.session_id,
        r.model,
        r.version,
        r.hidden_size,
        r.t + n,
        r.state,
        r.total + 1.0,
        r.created_at,
        clock() + TTL,
        r.record,
        r.t,
        b"12345678",
        answer,
    )


def test_the_footprint_is_the_packed_record_its_observations_and_the_overhead(
    clock: FakeClock,
) -> None:
    fresh = new(clock, "session-ffff")
    for r in (fresh, stepped(fresh, clock, 1), stepped(fresh, clock, 1024)):
        assert packed_size(r) == len(pack(r))
        assert footprint(r, 123) == SESSION_OVERHEAD_BYTES + len(pack(r)) + 123
    # The stored answer grows with the request: 4 (1 + H) bytes a step.
    assert packed_size(stepped(fresh, clock, 1024)) - packed_size(fresh) == 4 * 3 * 1024


def test_steps_beyond_the_budget_are_refused_whole_and_deletes_give_bytes_back(
    make_store: StoreFactory, clock: FakeClock
) -> None:
    async def go(store: SessionStore) -> None:
        recs = {sid: new(clock, sid) for sid in ("session-aaaa", "session-bbbb")}
        for r in recs.values():
            await store.create(r)
        assert await store.used_bytes() == sum(footprint(r) for r in recs.values())
        refused: SessionBudgetError | None = None
        refused_id = ""
        for _ in range(10):  # 2 sessions x 10 x 4 KiB: well past 20,000 bytes
            for sid, r in recs.items():
                nxt = stepped(r, clock, 512)
                try:
                    assert await store.advance(nxt, r.t, OBS)
                except SessionBudgetError as exc:
                    refused, refused_id = exc, sid
                    break
                recs[sid] = nxt
            if refused is not None:
                break
        assert refused is not None and refused.limit == BUDGET
        assert refused.used <= BUDGET and refused.retry_after > 0
        held = {sid: len(await store.recorded(sid)) for sid in recs}
        used = await store.used_bytes()
        assert used == sum(footprint(r, held[sid]) for sid, r in recs.items())
        assert used <= BUDGET
        # Nothing of the refused write landed: the next write at the same t still fits later.
        for sid, r in recs.items():
            assert (await store.get(sid)).t == r.t
        # The batched path refuses as False (the caller steps it alone, and hears the 429).
        r = recs[refused_id]
        assert await store.advance_many([stepped(r, clock, 512)], [r.t], [OBS]) == [False]
        assert await store.used_bytes() == used
        # A delete gives back exactly what the session counted.
        other = next(sid for sid in recs if sid != refused_id)
        gone, gone_obs = await store.take(other)
        assert await store.used_bytes() == used - footprint(gone, len(gone_obs))
        assert await store.advance(stepped(r, clock, 512), r.t, OBS)
        await store.create(new(clock, "session-cccc"))
        for sid in (refused_id, "session-cccc"):
            await store.delete(sid)
        assert await store.used_bytes() == 0

    run(make_store, go)


def test_expired_sessions_give_their_bytes_back(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        plain = new(clock, "session-eeee", rec=False)
        await store.create(plain)
        assert await store.advance(stepped(plain, clock, 1024), 0)  # 12 KiB of stored answer
        assert await store.used_bytes() == footprint(stepped(plain, clock, 1024))
        clock.advance(TTL + 1)
        # A write the budget would refuse first takes back what expired (no sweep needed).
        big = new(clock, "session-gggg")
        await store.create(big)
        for _ in range(3):
            nxt = stepped(big, clock, 512)
            assert await store.advance(nxt, big.t, OBS)
            big = nxt
        assert await store.used_bytes() == footprint(big, 3 * len(OBS))
        clock.advance(TTL + 1)
        # An expired recorded session: Redis takes its bytes back at once (its keys are gone
        # with it); the memory store holds its observations until the sweep hands them on.
        await store.sweep()
        assert [rec.session_id for rec, _ in await store.ended()] == (
            ["session-gggg"] if isinstance(store, MemorySessionStore) else []
        )
        assert await store.used_bytes() == 0
        if isinstance(store, MemorySessionStore):  # Redis expires keys on its own clock
            with pytest.raises(SessionMissingError):
                await store.get("session-eeee")

    run(make_store, go)


def test_a_sweep_takes_back_what_expired(make_store: StoreFactory, clock: FakeClock) -> None:
    async def go(store: SessionStore) -> None:
        for i in range(3):
            r = new(clock, f"session-s{i:03d}")
            await store.create(r)
            assert await store.advance(stepped(r, clock, 64), 0, OBS[:512])
        assert await store.used_bytes() == 3 * footprint(stepped(r, clock, 64), 512)
        clock.advance(TTL + 1)
        await store.sweep()
        await store.ended()
        assert await store.used_bytes() == 0

    run(make_store, go)


# -- the API ---------------------------------------------------------------------------------
@pytest.fixture(params=["memory", "redis"])
def store_settings(request: pytest.FixtureRequest) -> dict[str, Any]:
    if request.param == "memory":
        return {}
    return {
        "session_store": request.getfixturevalue("redis_url"),
        "redis_prefix": request.getfixturevalue("redis_prefix"),
    }


def test_recorded_sessions_beyond_the_budget_answer_429_until_sessions_end(
    make_client: AppFactory, clock: FakeClock, tmp_path: Path, store_settings: dict[str, Any]
) -> None:
    budget = 40_000
    client = make_client(
        clock=clock,
        max_session_bytes=budget,
        label_store=f"sqlite:///{tmp_path / 'labels.sqlite'}",
        **store_settings,
    )
    obs = (np.arange(512, dtype=np.float32).reshape(256, 2) / 512).tolist()  # 2 KiB recorded
    ids = [
        client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()["session_id"]
        for _ in range(3)
    ]
    t = dict.fromkeys(ids, 0)
    refused: Any = None
    for _ in range(8):  # up to 2,048 steps each (max_label_steps): ~50 KB if all fit
        for sid in ids:
            answer = client.post(
                f"/v1/sessions/{sid}/steps", json={"t": t[sid], "observations": obs}
            )
            if answer.status_code == 429:
                refused = (sid, answer)
                break
            assert answer.status_code == 200, answer.text
            t[sid] += 256
        if refused is not None:
            break
    assert refused is not None, "the budget never filled"
    sid, answer = refused
    body = answer.json()
    assert answer.headers["content-type"] == "application/problem+json"
    assert body["type"] == "urn:spectator:problem:session-limit"
    assert "SPECTATOR_MAX_SESSION_BYTES" in body["detail"] and "DELETE" in body["detail"]
    assert body["limit_bytes"] == budget and body["used_bytes"] <= budget
    assert int(answer.headers["Retry-After"]) >= 1
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == t[sid]  # nothing changed
    full = client.post("/v1/sessions", json={"model": "key-csc", "record": True})
    assert full.status_code in (201, 429)  # an idle session may still fit; its steps do not
    # Ending another session makes room: the refused request, retried, is answered.
    other = next(s for s in ids if s != sid)
    assert client.delete(f"/v1/sessions/{other}").status_code == 200
    again = client.post(f"/v1/sessions/{sid}/steps", json={"t": t[sid], "observations": obs})
    assert again.status_code == 200, again.text
    # Expired sessions give their bytes back too.
    clock.advance(client.app.state.spectator.settings.session_ttl_s + 1)
    assert client.portal is not None
    client.portal.call(client.app.state.spectator.sessions.sweep)
    assert client.portal.call(client.app.state.spectator.store.used_bytes) == 0
    assert "spectator_session_bytes 0.0" in client.get("/metrics").text
    fresh = [
        client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()["session_id"]
        for _ in range(2)
    ]
    for sid in fresh:
        for k in range(4):
            step = client.post(
                f"/v1/sessions/{sid}/steps", json={"t": 256 * k, "observations": obs}
            )
            assert step.status_code == 200, step.text


def test_the_vector_route_answers_the_budget_per_item(
    make_client: AppFactory, tmp_path: Path, store_settings: dict[str, Any]
) -> None:
    client = make_client(
        max_session_bytes=8_192, label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", **store_settings
    )

    def create() -> Any:
        return client.post("/v1/sessions", json={"model": "key-csc", "record": True})

    ids: list[str] = []
    for _ in range(100):  # fill: the room left < one idle session (about 500 bytes)
        made = create()
        if made.status_code != 201:
            break
        ids.append(made.json()["session_id"])
    assert made.status_code == 429 and "SPECTATOR_MAX_SESSION_BYTES" in made.json()["detail"]
    assert len(ids) > 4
    t = dict.fromkeys(ids[2:], 0)
    for k in range(1000):  # one step at a time (8 bytes recorded each) until one is refused
        sid = ids[2 + k % (len(ids) - 2)]
        one = {"t": t[sid], "observations": [[0.1, 0.2]]}
        step = client.post(f"/v1/sessions/{sid}/steps", json=one)
        if step.status_code == 429:
            break
        assert step.status_code == 200, step.text
        t[sid] += 1
    else:
        pytest.fail("the budget never refused a step")
    items = [{"session_id": sid, "t": 0, "observation": [0.1, 0.2]} for sid in ids[:2]]
    answer = client.post("/v1/steps", json={"items": items})
    assert answer.status_code == 200, answer.text
    assert answer.json()["errors"] == 2
    for item in answer.json()["items"]:
        assert item["error"]["status"] == 429
        assert item["error"]["type"] == "urn:spectator:problem:session-limit"
        assert "SPECTATOR_MAX_SESSION_BYTES" in item["error"]["detail"]
    assert client.delete(f"/v1/sessions/{ids[-1]}").status_code == 200
    again = client.post("/v1/steps", json={"items": items})
    assert again.json()["errors"] == 0, again.text


def test_a_redis_session_recorded_as_a_string_goes_on_after_the_upgrade(
    redis_url: str, redis_prefix: str, clock: FakeClock
) -> None:
    """Before the budget, Redis kept a recorded session's observations as one string grown
    by APPEND (and no byte count n): such a session steps on, is read and deleted whole."""
    settings = Settings(
        session_store=redis_url,
        redis_prefix=redis_prefix,
        session_ttl_s=TTL,
        max_session_bytes=BUDGET,
    )

    async def go() -> None:
        store = RedisSessionStore.from_settings(settings, clock)
        try:
            r = new(clock, "session-llll")
            await store.create(r)
            session_key, _, obs_key = store._keys(r.session_id)
            await store._redis.hdel(session_key, "n")  # as the old CREATE left it
            await store._redis.set(obs_key, b"old!" * 8)
            nxt = stepped(r, clock, 1)
            assert await store.advance(nxt, 0, b"new!")
            assert await store.recorded(r.session_id) == b"old!" * 8 + b"new!"
            assert await store.used_bytes() == footprint(nxt, 36)
            rec, obs = await store.take(r.session_id)
            assert rec.t == 1 and obs == b"old!" * 8 + b"new!"
            assert await store.used_bytes() == 0
        finally:
            await store.close()

    asyncio.run(go())


def test_redis_holds_recorded_observations_at_about_their_size(
    redis_url: str, redis_prefix: str, clock: FakeClock
) -> None:
    """One string grown by APPEND held 160 KiB for 64 KiB recorded in two requests (Redis
    doubles a growing string's allocation); the list of chunks holds about what it records."""
    settings = Settings(session_store=redis_url, redis_prefix=redis_prefix, session_ttl_s=TTL)

    async def go() -> None:
        store = RedisSessionStore.from_settings(settings, clock)
        try:
            r = new(clock, "session-mmmm")
            await store.create(r)
            for _ in range(2):
                nxt = stepped(r, clock, 1)
                assert await store.advance(nxt, r.t, bytes(32768))
                r = nxt
            held = await store._redis.memory_usage(store._keys(r.session_id)[2], samples=0)
            assert held < 1.3 * 65536
            assert await store.recorded(r.session_id) == bytes(65536)
        finally:
            await store.close()

    asyncio.run(go())


def test_the_redis_budget_is_shared_by_every_worker(
    redis_url: str, redis_prefix: str, clock: FakeClock
) -> None:
    settings = Settings(
        session_store=redis_url,
        redis_prefix=redis_prefix,
        session_ttl_s=TTL,
        max_session_bytes=BUDGET,
    )

    async def go() -> None:
        one = RedisSessionStore.from_settings(settings, clock)
        two = RedisSessionStore.from_settings(settings, clock)  # another worker
        try:
            r = new(clock, "session-wwww")
            await one.create(r)
            for _ in range(4):  # 4 x (4 KiB recorded) + a 6 KiB answer: ~23 KB > 20,000
                nxt = stepped(r, clock, 512)
                try:
                    await one.advance(nxt, r.t, OBS)
                except SessionBudgetError:
                    break
                r = nxt
            else:
                pytest.fail("the budget never refused a step")
            assert await two.used_bytes() == await one.used_bytes()
            with pytest.raises(SessionBudgetError):
                await two.advance(stepped(r, clock, 512), r.t, OBS)
            await two.delete("session-wwww")
            assert await one.used_bytes() == 0
        finally:
            await one.close()
            await two.close()

    asyncio.run(go())
