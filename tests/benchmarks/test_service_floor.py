"""The service benchmark's bare vector floor answers what the real vector step answers, in
shape and about in size (so that the floor's figure is the same work minus ours), and the
summary the benchmark writes into docs/guide/service.md states each target's verdict."""

from __future__ import annotations

from pathlib import Path

import orjson
import pytest
from fastapi.testclient import TestClient

from benchmarks import service_bare
from benchmarks.service import _models_dir
from benchmarks.service_load import LoadResult
from benchmarks.service_report import guide_summary
from spectator.service import Settings, create_app


@pytest.fixture(scope="module")
def models() -> Path:
    return _models_dir()


def test_the_floor_answers_the_real_steps_shape_and_size(models: Path) -> None:
    app = create_app(Settings(models_dir=models, poll_interval_s=0))
    app.state.spectator.registry.scan()  # loaded now, as the benchmark's profile does
    real = TestClient(app)
    with real:
        ids = [
            real.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
            for _ in range(64)
        ]
        body = {"items": [{"session_id": s, "t": 0, "observation": [0.31, 0.62]} for s in ids]}
        ours = real.post("/v1/steps", json=body)
    floor = TestClient(service_bare.app).post("/v1/steps", json=body)
    assert ours.status_code == floor.status_code == 200
    a, b = orjson.loads(ours.content), orjson.loads(floor.content)
    assert a["errors"] == b["errors"] == 0 and len(a["items"]) == len(b["items"]) == 64
    assert set(a["items"][0]) == set(b["items"][0])
    assert len(a["items"][0]["hidden"]) == len(b["items"][0]["hidden"])
    assert len(a["items"][0]["cell"]) == len(b["items"][0]["cell"])
    assert 0.8 < len(floor.content) / len(ours.content) < 1.25
    assert floor.content.endswith(b'"errors":0}')  # what the load client checks


def _result(rate: float, server_ms: float) -> LoadResult:
    requests = int(rate * 2)
    return LoadResult(
        requests, 2.0, [0.001] * requests, 0, requests, 0.1, server_ms * requests / 1e3
    )


def test_the_guide_summary_gives_each_verdict_and_the_floor() -> None:
    seq = {
        "bare FastAPI endpoint": LoadResult(3, 1.0, [0.001] * 3, 0),
        "step, memory store": LoadResult(3, 1.0, [0.0013] * 3, 0),
        "step, Redis store": LoadResult(3, 1.0, [0.0015] * 3, 0),
    }
    conc = {
        "bare FastAPI endpoint": _result(1000, 0.5),
        "step, memory store": _result(800, 0.6),
        "step, Redis store": _result(400, 0.7),
    }
    vector = {"bare FastAPI endpoint": _result(1600, 0.4), "step, memory store": _result(500, 1.6)}
    profile = {"bare": 180.0, "step": 270.0, "vector": 1000.0}
    body = "…\nDecision: off by default (SPECTATOR_MICROBATCH=false): it raises p50 by 25%.\n"
    text = guide_summary(seq, conc, vector, profile, body)
    assert "| sequential step p50 / bare | ≤ 1.2× | 1.30× | missed by 8% |" in text
    assert "| 64 sessions' throughput / bare | ≥ 0.7× | 0.80× | met |" in text
    assert "| Redis throughput / memory | ≥ 0.6× | 0.50× | missed by 17% |" in text
    assert "served 102,400 env-steps/s at 0.400 ms" in text and "(4.0× the floor's CPU)" in text
    assert (
        "Micro-batching: off by default (SPECTATOR_MICROBATCH=false): it raises p50 by 25%." in text
    )
