"""10,000 idle sessions expiring at once, in both stores: they all answer 410 afterwards, a
live session keeps stepping, nothing of them stays in memory (or in Redis), and the sweep
that drops them is one short pass. Figures print as ``reliability:`` lines (``pytest -s``).
"""

from __future__ import annotations

import asyncio
import gc
import time
import tracemalloc

import pytest
import redis
from fastapi.testclient import TestClient
from service_helpers import AppFactory, FakeClock

N = 10_000


def _create_many(client: TestClient, n: int) -> list[str]:
    sessions = client.app.state.spectator.sessions  # type: ignore[attr-defined]

    async def create() -> list[str]:
        ids: list[str] = []
        for _ in range(0, n, 100):  # a hundred at a time: quick, and bounded concurrency
            batch = [sessions.create("key-csc", None, False) for _ in range(min(100, n - len(ids)))]
            ids += [rec.session_id for rec in await asyncio.gather(*batch)]
        return ids

    assert client.portal is not None
    return client.portal.call(create)


def _step(client: TestClient, sid: str, t: int) -> int:
    body = {"t": t, "observations": [[0.1, 0.2]]}
    return client.post(f"/v1/sessions/{sid}/steps", json=body).status_code


@pytest.mark.slow
def test_ten_thousand_idle_sessions_expire_at_once_in_memory(
    make_client: AppFactory, clock: FakeClock
) -> None:
    # A TTL of 600 s sweeps every 30 s of real time: only the sweeps called here run.
    client = make_client(clock=clock, session_ttl_s=600, max_sessions=2 * N, expired_memory_s=60)
    store = client.app.state.spectator.store  # type: ignore[attr-defined]
    assert client.portal is not None
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        sids = _create_many(client, N)
        first, last = sids[0], sids[-1]
        del sids  # what the test holds is not what the server holds
        held = tracemalloc.get_traced_memory()[0] - base
        clock.advance(300)
        live = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        assert _step(client, live, 0) == 200
        clock.advance(301)  # the ten thousand are past their TTL, the live one is not
        t0 = time.perf_counter()
        expired = client.portal.call(store.sweep)
        sweep_s = time.perf_counter() - t0
        assert expired == N and client.portal.call(store.count) == 1
        assert _step(client, live, 1) == 200
        assert client.get(f"/v1/sessions/{first}").status_code == 410
        assert client.get(f"/v1/sessions/{last}").status_code == 410
        clock.advance(61)  # past expired_memory_s: they are forgotten too
        client.portal.call(store.sweep)
        assert client.get(f"/v1/sessions/{first}").status_code == 404
        gc.collect()
        left = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert left < held * 0.1, (held, left)
    print(
        f"\nreliability: 10k-expiry-memory: sessions={N}, sweep_s={sweep_s:.3g}, "
        f"held_mib={held / 2**20:.3g}, left_after_forget_mib={left / 2**20:.3g}"
    )


@pytest.mark.slow
@pytest.mark.services
def test_ten_thousand_idle_sessions_expire_at_once_in_redis(
    make_client: AppFactory, redis_url: str, redis_prefix: str
) -> None:
    client = make_client(
        session_store=redis_url, redis_prefix=redis_prefix, session_ttl_s=5, max_sessions=2 * N
    )
    r = redis.Redis.from_url(redis_url)
    try:
        started = time.monotonic()
        sids = _create_many(client, N)
        created = time.monotonic()
        assert len(set(sids)) == N
        store = client.app.state.spectator.store  # type: ignore[attr-defined]
        assert client.portal is not None
        counted = _wait(lambda: client.portal.call(store.count) == 0, 30) - created  # type: ignore[union-attr]
        live = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        steps = 0

        def live_steps_and_keys_gone() -> bool:
            nonlocal steps
            assert _step(client, live, steps) == 200  # a live session steps on meanwhile
            steps += 1
            keys = set(r.scan_iter(match=f"{redis_prefix}s:*", count=5000))
            return keys <= {f"{redis_prefix}s:{live}".encode()}

        # Redis drops the expired keys itself, sampling them in the background.
        gone = _wait(live_steps_and_keys_gone, 60)
        assert client.get(f"/v1/sessions/{sids[0]}").status_code == 410
    finally:
        r.close()
    print(
        f"\nreliability: 10k-expiry-redis: sessions={N}, created_in_s={created - started:.3g}, "
        f"ttl_s=5, counted_zero_after_s={counted:.3g}, "
        f"keys_gone_after_s={gone - created:.3g}"
    )


def _wait(condition, timeout: float) -> float:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
    return time.monotonic()
