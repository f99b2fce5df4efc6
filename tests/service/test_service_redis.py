"""The app on the Redis store: two apps (as two workers) share sessions, a new app (a
restarted server) continues every episode with identical rewards, Redis expires idle
sessions itself, and the session limit holds across apps."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest
import redis
from service_helpers import AppFactory

from spectator.models import load_checkpoint


@pytest.fixture
def redis_settings(redis_url: str, redis_prefix: str) -> dict[str, object]:
    return {"session_store": redis_url, "redis_prefix": redis_prefix}


def _step(client, sid: str, t: int, obs: np.ndarray) -> dict:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": obs.tolist()})
    assert r.status_code == 200, r.text
    return r.json()


def test_two_workers_share_sessions_and_a_restart_loses_nothing(
    make_client: AppFactory,
    redis_settings: dict[str, object],
    checkpoint_dir: Path,
    rng: np.random.Generator,
) -> None:
    a = make_client(**redis_settings)
    b = make_client(**redis_settings)
    obs = rng.uniform(size=(3, 8, 2)).astype(np.float32)  # 3 episodes, 8 steps
    sids = [
        a.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"] for _ in range(3)
    ]
    rewards = np.zeros((3, 8), np.float32)
    for t in range(4):  # alternate the workers step by step
        worker = (a, b)[t % 2]
        for e, sid in enumerate(sids):
            rewards[e, t] = _step(worker, sid, t, obs[e, t : t + 1])["rewards"][0]
    # A retry reaching the other worker gets the stored answer, not a second step.
    again = b.post(
        f"/v1/sessions/{sids[0]}/steps", json={"t": 3, "observations": obs[0, 3:4].tolist()}
    )
    assert (
        again.json()["rewards"][0] == rewards[0, 3] and again.headers["x-spectator-replayed"] == "1"
    )

    # A restart: the first app shuts down, a fresh one (nothing in memory) continues.
    a.__exit__(None, None, None)
    c = make_client(**redis_settings)
    items = [
        {"session_id": s, "t": 4, "observation": obs[e, 4].tolist()} for e, s in enumerate(sids)
    ]
    vector = c.post("/v1/steps", json={"items": items}).json()
    assert vector["errors"] == 0
    rewards[:, 4] = [i["reward"] for i in vector["items"]]
    for e, sid in enumerate(sids):
        rewards[e, 5:] = _step(c, sid, 5, obs[e, 5:])["rewards"]

    model = load_checkpoint(checkpoint_dir / "key-csc" / "v1.safetensors").model
    for e, expected in enumerate(model.predict(list(obs))):
        np.testing.assert_allclose(rewards[e], expected.rewards, atol=1e-6, rtol=1e-6)
    summary = b.delete(f"/v1/sessions/{sids[1]}").json()
    assert summary["steps"] == 8
    assert summary["return"] == pytest.approx(float(rewards[1].sum()), abs=1e-5)
    assert c.get(f"/v1/sessions/{sids[1]}").status_code == 404
    assert b.get("/readyz").json()["store"] == "redis"


def test_state_is_stored_compactly(
    make_client: AppFactory, redis_settings: dict[str, object], redis_url: str
) -> None:
    client = make_client(**redis_settings)
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    _step(client, sid, 0, np.float32([[0.5, 0.5]]))
    raw = redis.Redis.from_url(redis_url)
    key = f"{redis_settings['redis_prefix']}s:{sid}"
    assert raw.hget(key, "t") == b"1"
    assert len(raw.hget(key, "rec") or b"") < 128  # packed float32, not JSON
    assert 0 < raw.pttl(key) <= 600_000
    raw.close()


def test_redis_expires_idle_sessions_and_remembers_them(
    make_client: AppFactory, redis_settings: dict[str, object]
) -> None:
    client = make_client(**redis_settings, session_ttl_s=0.3)
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    time.sleep(0.45)
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]})
    assert r.status_code == 410 and "replay" in r.json()["detail"]


def test_the_limit_holds_across_workers(
    make_client: AppFactory, redis_settings: dict[str, object]
) -> None:
    a = make_client(**redis_settings, max_sessions=2)
    b = make_client(**redis_settings, max_sessions=2)
    assert a.post("/v1/sessions", json={"model": "key-csc"}).status_code == 201
    assert b.post("/v1/sessions", json={"model": "key-csc"}).status_code == 201
    r = a.post("/v1/sessions", json={"model": "key-csc"})
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    assert b.get("/metrics").text.count("spectator_sessions_active 2.0") == 1


def test_more_concurrent_requests_than_connections_wait_for_one(
    make_client: AppFactory, redis_settings: dict[str, object]
) -> None:
    # redis-py's default pool raised "Too many connections" past 100 requests in flight on
    # one worker, which answered 503 (found by the 10,000-session expiry test).
    client = make_client(**redis_settings, redis_max_connections=4)
    sessions = client.app.state.spectator.sessions  # type: ignore[attr-defined]

    async def burst() -> list[str]:
        recs = await asyncio.gather(*(sessions.create("key-csc", None, False) for _ in range(200)))
        return [rec.session_id for rec in recs]

    assert client.portal is not None
    assert len(set(client.portal.call(burst))) == 200


def test_an_unreachable_redis_is_503_not_500(make_client: AppFactory) -> None:
    client = make_client(wait=False, session_store="redis://127.0.0.1:1/0")
    deadline = time.monotonic() + 5
    while not client.app.state.spectator.registry.loaded and time.monotonic() < deadline:  # type: ignore[attr-defined]
        time.sleep(0.01)
    r = client.get("/readyz")
    assert r.status_code == 503 and r.json()["type"].endswith("store-unavailable")
    r = client.post("/v1/sessions", json={"model": "key-csc"})
    assert r.status_code == 503 and r.headers["retry-after"] == "1"


def test_after_a_restart_without_its_version_a_session_is_410(
    make_client: AppFactory, redis_settings: dict[str, object], tmp_path: Path
) -> None:
    a = make_client(**redis_settings)
    sid = a.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    b = make_client(**redis_settings, models_dir=tmp_path)  # that version is gone
    r = b.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]})
    assert r.status_code == 410 and r.json()["type"].endswith("model-version-retired")
