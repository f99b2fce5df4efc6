"""A real ``spectator serve`` (uvicorn) on 127.0.0.1: streamed rewards equal the models and
/v1/rewards over the wire, errors are problem+json, two workers share sessions through
Redis (a server killed with SIGKILL under load: ``test_faults.py``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from e2e_helpers import ROOT, StartServer

from spectator.models import load_checkpoint

pytestmark = pytest.mark.slow


def _model(e2e_models: Path):
    return load_checkpoint(e2e_models / "key-csc" / "v1.safetensors").model


def _step(client: httpx.Client, sid: str, t: int, obs: np.ndarray) -> dict:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": obs.tolist()})
    assert r.status_code == 200, r.text
    return r.json()


def test_streaming_over_http_equals_the_model_and_scoring(
    start_server: StartServer, e2e_models: Path, rng: np.random.Generator
) -> None:
    server = start_server()
    obs = rng.uniform(size=(12, 2)).astype(np.float32)
    with httpx.Client(base_url=server.url) as client:
        created = client.post("/v1/sessions", json={"model": "key-csc"}).json()
        sid = created["session_id"]
        answers = [_step(client, sid, t, obs[t : t + 1]) for t in range(6)] + [
            _step(client, sid, 6, obs[6:])
        ]
        rewards = np.concatenate([a["rewards"] for a in answers]).astype(np.float32)
        hidden = np.concatenate([a["hidden"] for a in answers]).astype(np.float32)
        scored = client.post(
            "/v1/rewards", json={"model": "key-csc", "trajectories": [obs.tolist()]}
        ).json()
        summary = client.delete(f"/v1/sessions/{sid}").json()
    expected = _model(e2e_models).predict([obs])[0]
    np.testing.assert_allclose(
        created["hidden"], _model(e2e_models).initial_state(1).h[0], atol=1e-7
    )
    np.testing.assert_allclose(rewards, expected.rewards, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(hidden, expected.hidden, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(scored["rewards"][0], rewards, atol=1e-6, rtol=1e-6)
    assert summary["steps"] == 12 and summary["return"] == pytest.approx(
        float(expected.returns), abs=1e-5
    )


def test_errors_over_the_wire_are_problems(start_server: StartServer) -> None:
    server = start_server(max_body_bytes="2048")
    with httpx.Client(base_url=server.url) as client:
        sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        cases = [
            (
                client.post(
                    f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.1, 0.2]] * 300}
                ),
                413,
            ),
            (
                client.post(
                    f"/v1/sessions/{sid}/steps",
                    content=(b" " * 700 for _ in range(4)),
                    headers={"content-type": "application/json"},
                ),
                413,
            ),
            (
                client.post(
                    f"/v1/sessions/{sid}/steps",
                    content=b'{"t":0,"observations":[[NaN,1]]}',
                    headers={"content-type": "application/json"},
                ),
                422,
            ),
            (
                client.post(
                    f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[1, 2, 3]]}
                ),
                422,
            ),
            (
                client.post(f"/v1/sessions/{sid}/steps", json={"t": 4, "observations": [[1, 2]]}),
                409,
            ),
            (
                client.post(
                    "/v1/sessions/nosuchsession/steps", json={"t": 0, "observations": [[1, 2]]}
                ),
                404,
            ),
            (client.post("/v1/sessions", json={"model": "nope-csc"}), 404),
            (
                client.post(
                    "/v1/sessions", content=b"{", headers={"content-type": "application/json"}
                ),
                400,
            ),
        ]
        for r, status in cases:
            assert r.status_code == status, r.text
            assert r.headers["content-type"] == "application/problem+json"
            assert r.json()["status"] == status
        assert (
            client.post(
                f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.1, 0.2]]}
            ).status_code
            == 200
        )


def _worker_clients(url: str, tries: int = 60) -> dict[int, httpx.Client]:
    """Keep-alive clients, one per worker process (a connection stays on one worker)."""
    clients: dict[int, httpx.Client] = {}
    for _ in range(tries):
        client = httpx.Client(base_url=url)
        pid = client.get("/healthz").json()["pid"]
        if pid in clients:
            client.close()
        else:
            clients[pid] = client
        if len(clients) == 2:
            break
    return clients


def test_two_workers_share_sessions_through_redis(
    start_server: StartServer,
    redis_url: str,
    redis_prefix: str,
    e2e_models: Path,
    rng: np.random.Generator,
) -> None:
    server = start_server("--workers", "2", "--store", redis_url, redis_prefix=redis_prefix)
    clients = _worker_clients(server.url)
    try:
        assert len(clients) == 2, "the kernel never sent a connection to the second worker"
        first, second = clients.values()
        obs = rng.uniform(size=(8, 2)).astype(np.float32)
        sid = first.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        rewards = [
            _step((first, second)[t % 2], sid, t, obs[t : t + 1])["rewards"][0] for t in range(8)
        ]
        again = first.post(
            f"/v1/sessions/{sid}/steps", json={"t": 7, "observations": obs[7:].tolist()}
        )
        assert again.json()["rewards"][0] == rewards[7]  # a retry on the other worker
    finally:
        for client in clients.values():
            client.close()
    np.testing.assert_allclose(
        rewards, _model(e2e_models).predict([obs])[0].rewards, atol=1e-6, rtol=1e-6
    )


def test_the_cli_refuses_several_workers_on_the_memory_store_and_help_stays_light() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "spectator.cli", "serve", "--workers", "2", "--port", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--store redis://" in r.stderr
    probe = "import sys, spectator.cli; assert not {'torch', 'service'} & set(sys.modules)"
    assert subprocess.run([sys.executable, "-c", probe], cwd=ROOT, timeout=60).returncode == 0
