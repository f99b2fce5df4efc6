"""A session the server lost (404) or expired (410) is rebuilt by replaying the episode into a
new session, and the episode goes on with the rewards it would have had."""

from __future__ import annotations

import asyncio
from pathlib import Path

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES, AppFactory, FakeClock, Forwarder

from spectator.client import AsyncRewardClient, RewardClient, SessionExpired, SessionNotFound
from spectator.models import load_checkpoint
from spectator.service import Settings, create_app


def _expected(key_csc: Path, obs: np.ndarray) -> np.ndarray:
    return load_checkpoint(key_csc).model.predict([obs])[0].rewards


def test_a_lost_session_is_replayed_in_one_request(
    app,
    forwarder: Forwarder,
    reward_client: RewardClient,
    key_csc: Path,
    rng: np.random.Generator,
) -> None:
    obs = rng.uniform(size=(10, 2)).astype(np.float32)
    session = reward_client.session("key-csc")
    first = session.id
    rewards = [session.step(o).reward for o in obs[:6]]
    assert app.delete(f"/v1/sessions/{first}").status_code == 200  # the server forgets it
    replay_from = len(forwarder.seen)
    step = session.step(obs[6])
    assert step.replayed and session.id != first and session.state.replays == 1
    posted = [s for s in forwarder.seen[replay_from:] if s.path.endswith("/steps")]
    # the lost step, then one request with the whole episode so far, from t = 0
    assert [(s.body["t"], len(s.body["observations"])) for s in posted] == [(6, 1), (0, 7)]
    rewards += [step.reward] + [session.step(o).reward for o in obs[7:]]
    np.testing.assert_allclose(rewards, _expected(key_csc, obs), atol=1e-5, rtol=1e-5)
    assert app.get(f"/v1/sessions/{session.id}").json()["steps"] == 10
    assert session.version == 1  # pinned: the replay used the same version


def test_an_expired_session_is_replayed_too(
    make_app: AppFactory, clock: FakeClock, key_csc: Path, rng: np.random.Generator
) -> None:
    app = make_app(clock=clock, session_ttl_s=60)
    client = RewardClient(
        "http://t", transport=httpx.MockTransport(Forwarder(app)), retries=FAST_RETRIES
    )
    obs = rng.uniform(size=(5, 2)).astype(np.float32)
    session = client.session("key-csc")
    rewards = [session.step(o).reward for o in obs[:3]]
    clock.advance(120)
    assert (
        app.post(
            f"/v1/sessions/{session.id}/steps", json={"t": 3, "observations": [[0.5, 0.5]]}
        ).status_code
        == 410
    )
    rewards += [session.step(o).reward for o in obs[3:]]
    assert session.state.replays == 1
    np.testing.assert_allclose(rewards, _expected(key_csc, obs), atol=1e-5, rtol=1e-5)


def test_without_recovery_the_loss_is_raised(
    app, reward_client: RewardClient, make_app: AppFactory, clock: FakeClock
) -> None:
    session = reward_client.session("key-csc", recover=False)
    session.step([0.2, 0.2])
    app.delete(f"/v1/sessions/{session.id}")
    with pytest.raises(SessionNotFound, match="replay"):
        session.step([0.2, 0.2])
    expiring = make_app(clock=clock, session_ttl_s=60)
    client = RewardClient(http_client=expiring)
    session = client.session("key-csc", recover=False)
    clock.advance(120)
    with pytest.raises(SessionExpired):
        session.step([0.2, 0.2])


def test_a_vector_step_recovers_the_lost_sessions_alone(
    app,
    forwarder: Forwarder,
    reward_client: RewardClient,
    key_csc: Path,
    rng: np.random.Generator,
) -> None:
    obs = rng.uniform(size=(3, 6, 2)).astype(np.float32)  # B,T,D
    sessions = [reward_client.session("key-csc") for _ in range(3)]
    got = np.zeros((3, 6), np.float32)
    for t in range(6):
        if t == 4:
            app.delete(f"/v1/sessions/{sessions[1].id}")
        got[:, t] = reward_client.step_vector(sessions, obs[:, t]).rewards
    assert [s.state.replays for s in sessions] == [0, 1, 0]
    model = load_checkpoint(key_csc).model
    for b, expected in enumerate(model.predict(list(obs))):
        np.testing.assert_allclose(got[b], expected.rewards, atol=1e-5, rtol=1e-5)


def test_the_async_client_has_the_same_surface_and_recovery(
    app_settings: dict, key_csc: Path, rng: np.random.Generator
) -> None:
    app = create_app(Settings(**app_settings))
    obs = rng.uniform(size=(3, 5, 2)).astype(np.float32)
    model = load_checkpoint(key_csc).model
    expected = [p.rewards for p in model.predict(list(obs))]

    async def main() -> None:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with AsyncRewardClient("http://t", transport=transport) as client:
                while not await client.ready():
                    await asyncio.sleep(0.01)
                assert {m.name for m in await client.models()} >= {"key-csc", "key-isnn"}
                assert (await client.model("key-csc")).hidden_size == 2
                session = await client.session("key-csc")
                rewards = [(await session.step(o)).reward for o in obs[0, :3]]
                async with httpx.AsyncClient(transport=transport, base_url="http://t") as raw:
                    await raw.delete(f"/v1/sessions/{session.id}")
                rewards += [(await session.step(o)).reward for o in obs[0, 3:]]
                assert session.state.replays == 1
                np.testing.assert_allclose(rewards, expected[0], atol=1e-5, rtol=1e-5)
                summary = await session.close()
                assert summary is not None and summary["steps"] == 5
                others = [await client.session("key-csc") for _ in range(2)]
                vec = [(await client.step_vector(others, obs[1:, t])).rewards for t in range(5)]
                for b in range(2):
                    np.testing.assert_allclose(
                        np.stack(vec)[:, b], expected[b + 1], atol=1e-5, rtol=1e-5
                    )
                scored = await client.rewards("key-csc", [obs[0]])
                np.testing.assert_allclose(scored.rewards[0], expected[0], atol=1e-5, rtol=1e-5)

    asyncio.run(main())
