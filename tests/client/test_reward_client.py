"""RewardClient against the real app: what a user relies on from each call."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest
from client_helpers import Forwarder

from spectator.client import (
    DEFAULT_URL,
    LabelConflict,
    ModelNotFound,
    RewardClient,
    SessionConflict,
    ValidationError,
)
from spectator.models import load_checkpoint


def _expected(key_csc: Path, obs: np.ndarray):
    return load_checkpoint(key_csc).model.predict([obs])[0]


def test_models_lists_what_the_server_serves(reward_client: RewardClient) -> None:
    models = {m.name: m for m in reward_client.models()}
    assert set(models) == {"key-csc", "key-ins", "key-emb", "key-isnn"}
    assert models["key-csc"].obs_names == ("x", "y") and models["key-csc"].hidden_size == 2
    assert models["key-isnn"].hidden_size == 0
    version = reward_client.model("key-csc")
    assert (version.name, version.version, version.obs_dim) == ("key-csc", 1, 2)
    assert reward_client.model("key-csc@1").version == 1


def test_a_session_streams_the_models_rewards_and_hidden_states(
    reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    obs = rng.uniform(size=(9, 2)).astype(np.float32)
    expected = _expected(key_csc, obs)
    with reward_client.session("key-csc") as session:
        np.testing.assert_allclose(
            session.h0, load_checkpoint(key_csc).model.initial_state(1).h[0], atol=1e-7
        )
        singles = [session.step(o) for o in obs[:4]]  # one observation (D,) at a time
        several = session.step(obs[4:])  # then five consecutive ones (n, D)
        assert session.t == 9
    rewards = np.concatenate([s.rewards for s in singles] + [several.rewards])
    hidden = np.concatenate([s.hidden for s in singles] + [several.hidden])
    np.testing.assert_allclose(rewards, expected.rewards, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(hidden, expected.hidden, atol=1e-5, rtol=1e-5)
    assert singles[0].reward == pytest.approx(float(expected.rewards[0]), abs=1e-6)
    assert [s.t for s in singles] == [1, 2, 3, 4] and several.t == 9
    assert session.close() is None  # closed once already, by the with block


def test_close_returns_the_summary(reward_client: RewardClient) -> None:
    session = reward_client.session("key-csc")
    step = session.step([[0.2, 0.5], [0.3, 0.5]])
    summary = session.close()
    assert summary is not None and summary["steps"] == 2
    assert summary["return"] == pytest.approx(float(step.rewards.sum()), abs=1e-5)


def test_stateless_scoring_equals_streaming(
    reward_client: RewardClient, rng: np.random.Generator
) -> None:
    trajectories = [rng.uniform(size=(n, 2)).astype(np.float32) for n in (5, 1, 8)]
    scored = reward_client.rewards("key-csc", [*trajectories, np.zeros((0, 2))])
    assert [len(r) for r in scored.rewards] == [5, 1, 8, 0]
    for traj, rewards, hidden in zip(trajectories, scored.rewards, scored.hidden, strict=False):
        with reward_client.session("key-csc") as session:
            streamed = session.step(traj)
        np.testing.assert_allclose(rewards, streamed.rewards, atol=1e-5, rtol=1e-5)
        np.testing.assert_allclose(hidden, streamed.hidden, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(scored.returns[:3], [r.sum() for r in scored.rewards[:3]], atol=1e-5)


def test_one_vector_step_advances_every_session(
    reward_client: RewardClient, forwarder: Forwarder, key_csc: Path, rng: np.random.Generator
) -> None:
    obs = rng.uniform(size=(3, 4, 2)).astype(np.float32)  # B,T,D
    sessions = [reward_client.session("key-csc") for _ in range(3)]
    before = forwarder.count("POST", "/v1/steps")
    got = np.stack([reward_client.step_vector(sessions, obs[:, t]).rewards for t in range(4)], 1)
    assert forwarder.count("POST", "/v1/steps") - before == 4
    model = load_checkpoint(key_csc).model
    for b, expected in enumerate(model.predict(list(obs))):
        np.testing.assert_allclose(got[b], expected.rewards, atol=1e-5, rtol=1e-5)
    assert [s.t for s in sessions] == [4, 4, 4]


def test_hidden_size_zero_models_stream_empty_hidden_states(
    reward_client: RewardClient, rng: np.random.Generator
) -> None:
    with reward_client.session("key-isnn") as session:
        step = session.step(rng.uniform(size=(3, 2)))
    assert step.hidden.shape == (3, 0) and session.h0.shape == (0,)
    scored = reward_client.rewards("key-isnn", [rng.uniform(size=(2, 2))])
    assert scored.hidden[0].shape == (2, 0)


def test_errors_arrive_as_the_client_exceptions(reward_client: RewardClient) -> None:
    with pytest.raises(ModelNotFound, match="key-csc"):  # the detail lists what is served
        reward_client.session("nope-csc")
    session = reward_client.session("key-csc")
    with pytest.raises(ValidationError) as bad:
        session.step([0.1, 0.2, 0.3])
    assert bad.value.type == "observation-length" and bad.value.status == 422
    session.step([0.1, 0.2])
    session.state.t = 7  # a client that lost count
    with pytest.raises(SessionConflict) as conflict:
        session.step([0.1, 0.2])
    assert conflict.value.expected_t == 1


def test_the_default_url_comes_from_spectator_url(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SPECTATOR_URL", raising=False)
    assert RewardClient().base_url == DEFAULT_URL == "http://127.0.0.1:8000"
    monkeypatch.setenv("SPECTATOR_URL", "http://rewards.example:9000/")
    assert RewardClient().base_url == "http://rewards.example:9000"
    assert RewardClient("http://other:1").base_url == "http://other:1"  # the argument wins


def test_the_token_is_sent_as_a_bearer_header(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str | None] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.headers.get("authorization"))
        return httpx.Response(200, json={"models": [], "directory": "/m"})

    RewardClient(token="s3cret-token-0123", transport=httpx.MockTransport(handler)).models()
    monkeypatch.setenv("SPECTATOR_TOKEN", "from-the-environment")
    RewardClient(transport=httpx.MockTransport(handler)).models()
    monkeypatch.delenv("SPECTATOR_TOKEN")
    RewardClient(transport=httpx.MockTransport(handler)).models()
    assert seen == ["Bearer s3cret-token-0123", "Bearer from-the-environment", None]


def test_labels_follow_the_api_contract_and_stay_idempotent_across_retries() -> None:
    bodies: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        import json

        body = json.loads(request.content)
        bodies.append(body)
        if len(bodies) == 1:
            raise httpx.ReadTimeout("answer lost", request=request)
        return httpx.Response(201, json={"episode_id": body["episode_id"], "stored": True})

    client = RewardClient(transport=httpx.MockTransport(handler), retries=2)
    answer = client.label("key-csc", [[0.1, 0.2], [0.3, 0.4]], 1.5, source="human")
    assert (answer["stored"], len(bodies)) == (True, 2)
    assert bodies[0] == bodies[1]  # the resend is the same label, same made-up episode id
    assert bodies[0]["model"] == "key-csc" and bodies[0]["return"] == 1.5
    assert bodies[0]["observations"] == [
        [pytest.approx(0.1), pytest.approx(0.2)],
        [pytest.approx(0.3), pytest.approx(0.4)],
    ]
    assert bodies[0]["source"] == "human" and len(bodies[0]["episode_id"]) >= 16
    client.label("key-csc", [[0.1, 0.2]], -1.0, episode_id="ep-7")
    assert bodies[-1]["episode_id"] == "ep-7" and "source" not in bodies[-1]


def test_the_real_app_works_as_an_http_client(app) -> None:
    # Starlette's TestClient is an httpx.Client: the client can use it directly.
    client = RewardClient(http_client=app)
    with client.session("key-csc") as session:
        assert session.step([0.5, 0.5]).rewards.shape == (1,)
    assert client.ready()


def test_labels_against_the_real_app(
    reward_client: RewardClient, forwarder: Forwarder, rng: np.random.Generator
) -> None:
    obs = rng.uniform(size=(6, 2)).astype(np.float32)
    stored = reward_client.label("key-csc", obs, 1.25, source="oracle")
    assert (stored["steps"], stored["return"], stored["duplicate"]) == (6, 1.25, False)
    again = reward_client.label("key-csc", obs, 1.25, stored["episode_id"], source="oracle")
    assert again["duplicate"] and again["label_id"] == stored["label_id"]
    with pytest.raises(LabelConflict):  # the same episode id with another return
        reward_client.label("key-csc", obs, -3.0, stored["episode_id"], source="oracle")
    with reward_client.session("key-csc", record=True) as session:
        session.step(obs)
        by_session = session.label(2.0)
    assert by_session["session_id"] == session.id and by_session["steps"] == 6
    with reward_client.session("key-csc") as unrecorded:
        unrecorded.step(obs[0])
        with pytest.raises(LabelConflict):
            unrecorded.label(2.0)
    stats = reward_client.label_stats()
    assert "key-csc" in str(stats)


def test_observe_hc_needs_a_server_that_sends_the_cell_state() -> None:
    """A server older than the API's cell field: h still works, hc says what to do."""
    from spectator.client.wire import observed_state, parse_model_version, parse_step

    old = {
        "name": "key-csc",
        "versions": [
            {
                "version": 1,
                "obs_dim": 2,
                "obs_names": ["x", "y"],
                "hidden_size": 2,
                "h0": [0.1, 0.2],
            }
        ],
    }
    served = parse_model_version(old, None)
    assert served.c0 is None and served.state_size("h") == 2 and served.state_size("hc") == 4
    np.testing.assert_array_equal(served.initial_state("h"), np.float32([0.1, 0.2]))
    with pytest.raises(ValueError, match="upgrade the server, or observe='h'"):
        served.initial_state("hc")
    step = parse_step({"rewards": [0.5], "hidden": [[0.1, 0.2]], "t": 1}, 0, 1)
    assert step.cell is None
    with pytest.raises(ValueError, match="sends none"):
        observed_state(step.h, step.cell, "hc")
    with pytest.raises(ValueError, match="observe='htc' needs the LSTM cell state"):
        observed_state(step.h, step.cell, "htc")
    new = parse_step({"rewards": [0.5], "hidden": [[0.1, 0.2]], "cell": [1.5, -2.0], "t": 1}, 0, 1)
    np.testing.assert_array_equal(
        observed_state(new.h, new.cell, "hc"), np.float32([0.1, 0.2, 1.5, -2.0])
    )
    np.testing.assert_allclose(
        observed_state(new.h, new.cell, "htc"), np.float32([0.1, 0.2, np.tanh(1.5), np.tanh(-2)])
    )
    assert served.state_size("htc") == 4
