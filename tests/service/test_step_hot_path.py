"""The per-step hot path: the digest a session keeps of its last request's observations
(retries are recognised by index and digest: one 2-d row is its own digest, any other size
is hashed, -0.0 counts as 0.0, and the vector step's per-row digests equal the one-session
step's), and the step requests' way past FastAPI's telemetry check."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from spectator.service.session_record import DIGEST_BYTES, digest, row_digests


def test_one_two_d_row_is_its_own_digest_and_minus_zero_is_zero() -> None:
    x = np.array([[0.25, -1.5]], np.float32)
    assert digest(x) == x.tobytes() and len(digest(x)) == DIGEST_BYTES
    assert digest(np.array([[-0.0, 0.0]], np.float32)) == bytes(8)
    assert digest(np.array([[0.25, -1.5000001]], np.float32)) != digest(x)


@pytest.mark.parametrize("shape", [(1, 1), (2, 1), (1, 2), (3, 2), (1, 8), (4, 8), (1, 0)])
def test_every_size_gives_eight_bytes_and_sizes_do_not_collide(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=shape).astype(np.float32)
    d = digest(x)
    assert len(d) == DIGEST_BYTES
    assert digest(x.copy()) == d
    if x.size:
        other = x.copy()
        other.flat[-1] += 1.0
        assert digest(other) != d
    # Rows that are zero padding of each other are different requests.
    padded = np.zeros((shape[0] + 1, shape[1]), np.float32)
    padded[: shape[0]] = x
    if shape[1]:
        assert digest(padded) != d


@pytest.mark.parametrize("d", [0, 1, 2, 8])
def test_row_digests_are_each_rows_digest(d: int) -> None:
    rng = np.random.default_rng(d)
    x = rng.normal(size=(5, d)).astype(np.float32)
    x[0, :1] = -0.0
    rows = (x + np.float32(0.0)).tobytes()
    assert row_digests(rows, 5) == [digest(x[k : k + 1]) for k in range(5)]
    assert row_digests(b"", 0) == []


def test_a_one_row_retry_replays_and_another_row_conflicts(client: TestClient) -> None:
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    body = {"t": 0, "observations": [[0.2, -0.0]]}
    first = client.post(f"/v1/sessions/{sid}/steps", json=body)
    again = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.2, 0.0]]})
    assert first.status_code == again.status_code == 200
    assert again.content == first.content and again.headers["x-spectator-replayed"] == "1"
    other = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.2, 0.1]]})
    assert other.status_code == 409 and other.json()["type"].endswith("step-conflict")
    vector = {"items": [{"session_id": sid, "t": 0, "observation": [0.2, 0.0]}]}
    replayed = client.post("/v1/steps", json=vector).json()["items"][0]
    assert replayed["t"] == 1 and replayed["reward"] == first.json()["rewards"][0]


def test_step_requests_skip_fastapis_telemetry_check_and_others_do_not(
    client: TestClient,
) -> None:
    """The per-step requests go straight to the Starlette stack (service/api/app.py); every
    other request still passes FastAPI's native-telemetry check."""
    telemetry = getattr(client.app, "_native_telemetry", None)
    if telemetry is None:
        pytest.skip("this FastAPI has no native telemetry")
    calls: list[int] = []
    original = telemetry.enabled

    def counted() -> bool:
        calls.append(1)
        return bool(original())

    telemetry.enabled = counted
    try:
        sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        assert len(calls) == 1
        step = {"t": 0, "observations": [[0.2, 0.3]]}
        assert client.post(f"/v1/sessions/{sid}/steps", json=step).status_code == 200
        item = {"session_id": sid, "t": 1, "observation": [0.2, 0.3]}
        assert client.post("/v1/steps", json={"items": [item]}).status_code == 200
        assert len(calls) == 1
        assert client.get("/v1/models").status_code == 200
        assert len(calls) == 2
    finally:
        telemetry.enabled = original
