"""``POST /v1/steps``: a vector of sessions in one request, per-item errors, same rewards
as stepping each session alone; and micro-batching, which must not change an answer."""

from __future__ import annotations

import asyncio
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import AppFactory

from spectator.models import load_checkpoint


def _sessions(client: TestClient, n: int, model: str = "key-csc") -> list[str]:
    return [
        client.post("/v1/sessions", json={"model": model}).json()["session_id"] for _ in range(n)
    ]


def test_a_vector_step_equals_stepping_each_session(
    client: TestClient, checkpoint_dir: Path, rng: np.random.Generator
) -> None:
    model = load_checkpoint(checkpoint_dir / "key-csc" / "v1.safetensors").model
    toggle = _sessions(client, 1, "toggle-emb")[0]  # a second model version in the same request
    sids = _sessions(client, 5)
    obs = rng.uniform(size=(5, 4, 2)).astype(np.float32)  # B,T,D
    toggle_obs = rng.uniform(size=(4, 2)).astype(np.float32)
    got = np.zeros((5, 4), np.float32)
    got_h = np.zeros((5, 4, 2), np.float32)
    got_c = np.zeros((5, 4, 2), np.float32)
    for t in range(4):
        items = [
            {"session_id": s, "t": t, "observation": obs[b, t].tolist()} for b, s in enumerate(sids)
        ]
        items.insert(2, {"session_id": toggle, "t": t, "observation": toggle_obs[t].tolist()})
        r = client.post("/v1/steps", json={"items": items})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["errors"] == 0
        answers = [a for a in body["items"] if a["session_id"] != toggle]
        assert [a["session_id"] for a in answers] == sids and all(a["t"] == t + 1 for a in answers)
        got[:, t] = [a["reward"] for a in answers]
        got_h[:, t] = [a["hidden"] for a in answers]
        got_c[:, t] = [a["cell"] for a in answers]
    expected = model.predict(list(obs))
    for b in range(5):  # the cell state, stepped by hand
        state = None
        for t in range(4):
            _, _, state = model.predict_step(obs[b, t : t + 1], state)
            np.testing.assert_allclose(got_c[b, t], state.c[0].numpy(), atol=1e-6, rtol=1e-6)
    for b in range(5):
        np.testing.assert_allclose(got[b], expected[b].rewards, atol=1e-6, rtol=1e-6)
        np.testing.assert_allclose(got_h[b], expected[b].hidden, atol=1e-6, rtol=1e-6)
    toggle_model = load_checkpoint(checkpoint_dir / "toggle-emb" / "v1.safetensors").model
    assert client.get(f"/v1/sessions/{toggle}").json()["return"] == pytest.approx(
        float(toggle_model.predict([toggle_obs])[0].returns), abs=1e-5
    )


def test_items_fail_alone(client: TestClient) -> None:
    good, retried, late = _sessions(client, 3)
    first = client.post(
        f"/v1/sessions/{retried}/steps", json={"t": 0, "observations": [[0.1, 0.1]]}
    ).json()
    items = [
        {"session_id": good, "t": 0, "observation": [0.5, 0.5]},
        {"session_id": "unknownsession00", "t": 0, "observation": [0.5, 0.5]},
        {"session_id": retried, "t": 0, "observation": [0.1, 0.1]},  # a retry: the stored answer
        {"session_id": late, "t": 3, "observation": [0.5, 0.5]},
        {"session_id": late, "t": 0, "observation": [0.5]},
        {"session_id": good, "t": 1, "observation": [0.5, 0.6]},  # same session again: next step
        {"session_id": "../../x", "t": 0, "observation": [0.5, 0.5]},
    ]
    r = client.post("/v1/steps", json={"items": items})
    assert r.status_code == 200
    out = r.json()["items"]
    assert r.json()["errors"] == 4
    assert out[0]["t"] == 1 and "error" not in out[0]
    assert out[1]["error"]["status"] == 404
    assert out[2]["reward"] == first["rewards"][0] and out[2]["t"] == 1
    assert (
        out[3]["error"]["type"].endswith("step-out-of-order") and out[3]["error"]["expected_t"] == 0
    )
    assert out[4]["error"]["type"].endswith("observation-length")
    assert out[5]["t"] == 2
    assert out[6]["error"]["status"] == 404
    assert client.get(f"/v1/sessions/{good}").json()["t"] == 2
    assert client.get(f"/v1/sessions/{late}").json()["t"] == 0


def test_microbatching_joins_concurrent_steps_without_changing_answers(
    make_client: AppFactory,
) -> None:
    plain = make_client()
    batched = make_client(microbatch=True, microbatch_window_ms=20)
    state = batched.app.state.spectator  # type: ignore[attr-defined]
    sizes: list[int] = []
    original = state.batcher.on_batch
    state.batcher.on_batch = lambda n: (sizes.append(n), original(n))
    n = 8
    obs = np.linspace(0, 1, n * 3 * 2, dtype=np.float32).reshape(n, 3, 2)

    def run(client: TestClient) -> np.ndarray:
        sids = _sessions(client, n)

        async def go() -> np.ndarray:
            transport = httpx.ASGITransport(app=client.app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as ac:
                out = np.zeros((n, 3), np.float32)
                for t in range(3):
                    replies = await asyncio.gather(
                        *(
                            ac.post(
                                f"/v1/sessions/{s}/steps",
                                json={"t": t, "observations": [obs[b, t].tolist()]},
                            )
                            for b, s in enumerate(sids)
                        )
                    )
                    out[:, t] = [r.json()["rewards"][0] for r in replies]
                return out

        return client.portal.call(go)  # type: ignore[union-attr]

    # One (B, D) matmul rounds differently from B of them: equal to float32 rounding.
    np.testing.assert_allclose(run(batched), run(plain), atol=1e-6, rtol=1e-5)
    assert max(sizes) > 1, sizes  # concurrent requests did share a model call
    assert sum(sizes) == n * 3
