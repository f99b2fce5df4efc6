"""Sessions through the app: streamed rewards equal the models and /v1/rewards; step
indices make retries safe; several steps per request; DELETE's summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import ARCHS

from spectator.models import NumpyStepper, load_checkpoint


def _model(checkpoint_dir: Path, name: str):
    return load_checkpoint(checkpoint_dir / name / "v1.safetensors").model


def _create(client: TestClient, model: str, **extra: object) -> dict:
    r = client.post("/v1/sessions", json={"model": model, **extra})
    assert r.status_code == 201, r.text
    return r.json()


def _step(client: TestClient, sid: str, t: int, obs: list[list[float]]) -> dict:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": obs})
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.parametrize("arch", ARCHS)
def test_streamed_rewards_equal_the_model_and_the_scoring_endpoint(
    client: TestClient, checkpoint_dir: Path, rng: np.random.Generator, arch: str
) -> None:
    name = f"toggle-{arch}"
    model = _model(checkpoint_dir, name)
    obs = rng.normal(size=(9, 2)).astype(np.float32)
    created = _create(client, name)
    H = model.hidden_size
    np.testing.assert_allclose(created["hidden"], model.initial_state(1).h[0].numpy(), atol=1e-7)
    np.testing.assert_allclose(created["cell"], model.initial_state(1).c[0].numpy(), atol=1e-7)
    assert created["t"] == 0 and created["version"] == 1 and created["expires_at"].endswith("Z")

    sid = created["session_id"]
    one_by_one = [_step(client, sid, t, [obs[t].tolist()]) for t in range(4)]
    rest = _step(client, sid, 4, obs[4:].tolist())  # five steps in one request
    assert [a["t"] for a in one_by_one] == [1, 2, 3, 4] and rest["t"] == 9
    rewards = np.array([a["rewards"][0] for a in one_by_one] + rest["rewards"], np.float32)
    hidden = np.array([a["hidden"][0] for a in one_by_one] + rest["hidden"], np.float32)
    assert hidden.shape == (9, H)

    expected = model.predict([obs])[0]  # the batched torch forward
    np.testing.assert_allclose(rewards, expected.rewards, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(hidden, expected.hidden, atol=1e-6, rtol=1e-6)
    stepper = NumpyStepper.from_model(model)
    h, c, prev = stepper.initial_state(1)
    for t in range(9):
        r, h, c, prev = stepper.step(obs[t : t + 1], h, c, prev)
        assert rewards[t] == pytest.approx(float(r[0]), abs=1e-6)
        # cell: c after a request's last step (the rest of the recurrent state, with h)
        if t < 4:
            np.testing.assert_allclose(one_by_one[t]["cell"], c[0], atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(rest["cell"], c[0], atol=1e-6, rtol=1e-6)
    assert len(rest["cell"]) == H
    if H:
        assert np.ptp([a["cell"] for a in one_by_one]) > 0  # it moves

    scored = client.post("/v1/rewards", json={"model": name, "trajectories": [obs.tolist()]})
    assert scored.status_code == 200, scored.text
    body = scored.json()
    np.testing.assert_allclose(body["rewards"][0], rewards, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(body["hidden"][0], hidden.reshape(9, H), atol=1e-6, rtol=1e-6)

    summary = client.delete(f"/v1/sessions/{sid}")
    assert summary.status_code == 200
    s = summary.json()
    assert s["steps"] == 9 and s["model"] == name
    assert s["return"] == pytest.approx(float(expected.returns), abs=1e-5)
    assert s["return"] == pytest.approx(body["returns"][0], abs=1e-5)
    np.testing.assert_allclose(s["hidden"], hidden[-1], atol=1e-7)
    np.testing.assert_allclose(s["cell"], rest["cell"], atol=1e-7)
    assert client.delete(f"/v1/sessions/{sid}").status_code == 404


def test_a_retry_returns_the_same_answer_without_advancing(client: TestClient) -> None:
    sid = _create(client, "key-csc")["session_id"]
    first = client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.2, 0.3], [0.4, 0.5]]}
    )
    again = client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.2, 0.3], [0.4, 0.5]]}
    )
    assert first.status_code == again.status_code == 200
    assert again.content == first.content  # byte for byte
    assert again.headers["x-spectator-replayed"] == "1"
    assert "x-spectator-replayed" not in first.headers
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == 2

    nxt = _step(client, sid, 2, [[0.6, 0.7]])
    assert nxt["t"] == 3
    # The old request is no longer the last one: now it is out of order.
    stale = client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.2, 0.3], [0.4, 0.5]]}
    )
    assert stale.status_code == 409
    assert stale.json()["expected_t"] == 3


def test_a_retry_with_other_observations_is_a_conflict(client: TestClient) -> None:
    sid = _create(client, "key-csc")["session_id"]
    _step(client, sid, 0, [[0.2, 0.3]])
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.9, 0.3]]})
    assert r.status_code == 409
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["type"].endswith("step-conflict")
    assert r.json()["expected_t"] == 1


@pytest.mark.parametrize("t", [1, 5, 100])
def test_any_other_index_is_409_naming_the_expected_one(client: TestClient, t: int) -> None:
    sid = _create(client, "key-csc")["session_id"]
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": [[0.2, 0.3]]})
    assert r.status_code == 409
    body = r.json()
    assert body["type"] == "urn:spectator:problem:step-out-of-order"
    assert body["expected_t"] == 0 and "t = 0" in body["detail"]
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == 0


def test_versions_pin_and_the_session_info(client: TestClient) -> None:
    created = _create(client, "key-csc@1")
    assert created["version"] == 1
    info = client.get(f"/v1/sessions/{created['session_id']}").json()
    assert info["model"] == "key-csc" and info["t"] == 0 and info["steps"] == 0
    assert info["record"] is False and info["hidden"] == created["hidden"]
    assert _create(client, "key-csc", version=1)["version"] == 1
    clash = client.post("/v1/sessions", json={"model": "key-csc@1", "version": 2})
    assert clash.status_code == 422


def test_recorded_sessions_keep_their_observations(client: TestClient) -> None:
    created = _create(client, "key-csc", record=True)
    assert created["record"] is True
    sid = created["session_id"]
    _step(client, sid, 0, [[0.1, 0.2], [0.3, 0.4]])
    _step(client, sid, 2, [[0.5, 0.6]])
    app = client.app
    sessions = app.state.spectator.sessions  # type: ignore[attr-defined]
    got = client.portal.call(sessions.recorded, sid)  # type: ignore[union-attr]
    np.testing.assert_array_equal(got, np.float32([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]))
