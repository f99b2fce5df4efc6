"""name@version means the same weights everywhere: in one process, on every worker sharing
Redis, and across restarts (docs/guide/service.md, "The model registry"; docs/guide/
reliability.md, "Defects found and fixed").

A file whose weights differ from the ones its name@version was first served with is refused
(unlisted, 410 ``model-version-retired`` for requests that name it); a worker holding the
first weights keeps its sessions on them; a worker that never held them refuses the
session rather than continue it on other weights.
"""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import redis.asyncio as aioredis
from fastapi.testclient import TestClient
from service_helpers import AppFactory, make_model

from spectator.models import load_checkpoint, save_checkpoint
from spectator.service.version_pins import RedisVersionPins

X_SEED, Y_SEED = 7, 8


def _save(path: Path, seed: int, version: int) -> None:
    save_checkpoint(
        make_model("csc", "nav2d", seed=seed, obs_names=("x", "y")),
        path,
        task="key",
        version=version,
    )


def _rewards(path: Path, obs: np.ndarray) -> np.ndarray:
    return np.asarray(load_checkpoint(path).model.predict([obs])[0].rewards)


def _create(client: TestClient, model: str) -> str:
    r = client.post("/v1/sessions", json={"model": model})
    assert r.status_code == 201, r.text
    return str(r.json()["session_id"])


def _step(client: TestClient, sid: str, t: int, obs: np.ndarray) -> list[float]:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": obs.tolist()})
    assert r.status_code == 200, r.text
    return list(r.json()["rewards"])


def _refused(r: httpx.Response) -> str:
    """The detail of a 410 ``model-version-retired`` that names the conflict."""
    body = r.json()
    assert r.status_code == 410 and body["type"].endswith("model-version-retired"), body
    assert "other weights" in body["detail"], body
    return str(body["detail"])


def _listed(client: TestClient) -> list[str]:
    return [
        f"{m['name']}@{v}" for m in client.get("/v1/models").json()["models"] for v in m["versions"]
    ]


@pytest.fixture
def obs(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(size=(6, 2)).astype(np.float32)


# -- one process ------------------------------------------------------------------------------
def test_a_file_replaced_in_place_is_refused_and_its_sessions_stay_on_the_first_weights(
    make_client: AppFactory, tmp_path: Path, obs: np.ndarray, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "key-csc" / "v1.safetensors"
    _save(path, X_SEED, 1)
    expected_x = _rewards(path, obs)
    client = make_client(models_dir=tmp_path)
    sid = _create(client, "key-csc")
    first = _step(client, sid, 0, obs[:3])

    _save(path, Y_SEED, 1)  # other weights under the same name@version
    assert not np.allclose(_rewards(path, obs), expected_x)
    with caplog.at_level(logging.ERROR, logger="spectator.service.registry"):
        report = client.post("/v1/admin/reload").json()
    message = report["errors"][str(path)]
    assert "a version never changes" in message and str(path) not in message
    assert str(path) in caplog.text
    assert _listed(client) == []  # Y is not served as key-csc@1
    _refused(client.get("/v1/models/key-csc@1"))
    _refused(client.post("/v1/sessions", json={"model": "key-csc@1"}))
    _refused(client.post("/v1/sessions", json={"model": "key-csc"}))
    _refused(
        client.post("/v1/rewards", json={"model": "key-csc@1", "trajectories": [[[0.1, 0.2]]]})
    )
    # The session began on X and this process still holds X: it continues on X, never Y.
    later = _step(client, sid, 3, obs[3:])
    np.testing.assert_allclose(first + later, expected_x, atol=1e-6, rtol=1e-6)


def test_a_retired_version_restored_with_other_weights_stays_retired(
    make_client: AppFactory, tmp_path: Path, obs: np.ndarray, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "key-csc" / "v4.safetensors"
    _save(path, X_SEED, 4)
    original = path.read_bytes()
    expected_x = _rewards(path, obs)
    client = make_client(models_dir=tmp_path)
    sid = _create(client, "key-csc@4")
    first = _step(client, sid, 0, obs[:2])

    path.unlink()
    assert client.post("/v1/admin/reload").json()["retired"] == ["key-csc@4"]
    _save(path, Y_SEED, 4)
    with caplog.at_level(logging.ERROR, logger="spectator.service.registry"):
        report = client.post("/v1/admin/reload").json()
    message = report["errors"][str(path)]
    assert "a version never changes" in message and "this same file" in message
    assert message.count(str(path)) == 0  # the file is the key, named once
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].count(str(path)) == 1
    assert report["added"] == [] and _listed(client) == []  # the old weights are not relisted
    _refused(client.post("/v1/sessions", json={"model": "key-csc@4"}))
    later = _step(client, sid, 2, obs[2:])
    np.testing.assert_allclose(first + later, expected_x, atol=1e-6, rtol=1e-6)

    # The original file back: served again, to new sessions too.
    path.write_bytes(original)
    report = client.post("/v1/admin/reload").json()
    assert not report["errors"] and _listed(client) == ["key-csc@4"]
    again = _create(client, "key-csc")
    np.testing.assert_allclose(_step(client, again, 0, obs), expected_x, atol=1e-6, rtol=1e-6)


def test_new_versions_and_identical_copies_are_still_served(
    make_client: AppFactory, tmp_path: Path, obs: np.ndarray
) -> None:
    v1 = tmp_path / "key-csc" / "v1.safetensors"
    _save(v1, X_SEED, 1)
    client = make_client(models_dir=tmp_path)
    (tmp_path / "copy").mkdir()
    (tmp_path / "copy" / "v1.safetensors").write_bytes(v1.read_bytes())  # same content
    _save(tmp_path / "key-csc" / "v2.safetensors", Y_SEED, 2)
    report = client.post("/v1/admin/reload").json()
    assert report["added"] == ["key-csc@2"] and not report["errors"]
    assert _listed(client) == ["key-csc@1", "key-csc@2"]


# -- workers sharing Redis, and restarts ------------------------------------------------------
@pytest.fixture
def redis_settings(redis_url: str, redis_prefix: str) -> dict[str, object]:
    return {"session_store": redis_url, "redis_prefix": redis_prefix}


def test_a_second_worker_refuses_other_weights_and_never_steps_a_session_on_them(
    make_client: AppFactory,
    redis_settings: dict[str, object],
    tmp_path: Path,
    obs: np.ndarray,
) -> None:
    _save(tmp_path / "key-csc" / "v1.safetensors", 1, 1)
    a = make_client(models_dir=tmp_path, **redis_settings)
    b = make_client(models_dir=tmp_path, **redis_settings)  # polling is off in tests
    v3 = tmp_path / "key-csc" / "v3.safetensors"
    _save(v3, X_SEED, 3)
    original = v3.read_bytes()
    expected_x = _rewards(v3, obs)
    assert a.post("/v1/admin/reload").json()["added"] == ["key-csc@3"]
    sid = _create(a, "key-csc@3")
    first = _step(a, sid, 0, obs[:2])

    _save(v3, Y_SEED, 3)  # replaced behind the workers' backs
    # B never loaded v3: its first miss loads the file, finds Y, and refuses it.
    detail = _refused(b.post(f"/v1/sessions/{sid}/steps", json={"t": 2, "observations": [[0, 0]]}))
    assert "shared" in detail
    assert _listed(b) == ["key-csc@1"]
    _refused(b.post("/v1/sessions", json={"model": "key-csc@3"}))
    assert b.post("/v1/sessions", json={"model": "key-csc"}).json()["version"] == 1
    # A holds X: the session goes on there, on X.
    later = _step(a, sid, 2, obs[2:])
    np.testing.assert_allclose(first + later, expected_x, atol=1e-6, rtol=1e-6)

    # A restart with Y on disk and the record in Redis: Y is refused.
    a.__exit__(None, None, None)
    c = make_client(models_dir=tmp_path, **redis_settings)
    assert _listed(c) == ["key-csc@1"]
    _refused(c.post(f"/v1/sessions/{sid}/steps", json={"t": 6, "observations": [[0, 0]]}))

    # The original file back: the next fresh worker serves it and the session continues.
    v3.write_bytes(original)
    d = make_client(models_dir=tmp_path, **redis_settings)
    assert _listed(d) == ["key-csc@1", "key-csc@3"]
    again = _create(d, "key-csc@3")
    np.testing.assert_allclose(_step(d, again, 0, obs), expected_x, atol=1e-6, rtol=1e-6)


def test_the_first_worker_to_serve_a_version_fixes_its_weights(
    make_client: AppFactory, redis_settings: dict[str, object], tmp_path: Path
) -> None:
    """A worker that starts on Y after another recorded X refuses Y at its first load."""
    x_dir, y_dir = tmp_path / "x", tmp_path / "y"
    _save(x_dir / "key-csc" / "v3.safetensors", X_SEED, 3)
    _save(y_dir / "key-csc" / "v3.safetensors", Y_SEED, 3)
    a = make_client(models_dir=x_dir, **redis_settings)
    assert _listed(a) == ["key-csc@3"]
    b = make_client(models_dir=y_dir, **redis_settings)
    assert _listed(b) == []
    report = b.post("/v1/admin/reload").json()
    assert "a version never changes" in report["errors"][str(y_dir / "key-csc" / "v3.safetensors")]
    _refused(b.post("/v1/rewards", json={"model": "key-csc@3", "trajectories": [[[0.1, 0.2]]]}))


def test_an_unreachable_redis_refuses_unchecked_versions_with_503(
    make_client: AppFactory,
) -> None:
    client = make_client(wait=False, session_store="redis://127.0.0.1:1/0")
    body = {"model": "key-csc", "trajectories": [[[0.1, 0.2]]]}
    deadline = time.monotonic() + 10
    r = client.post("/v1/rewards", json=body)
    while r.json().get("type", "").endswith("models-loading") and time.monotonic() < deadline:
        time.sleep(0.01)  # the first load is still running
        r = client.post("/v1/rewards", json=body)
    assert r.status_code == 503 and r.json()["type"].endswith("store-unavailable"), r.text


def test_the_redis_record_keeps_the_first_claim(redis_url: str, redis_prefix: str) -> None:
    async def claims() -> tuple[dict[str, str], dict[str, str], dict[str, str]]:
        client = aioredis.Redis.from_url(redis_url)
        try:
            pins = RedisVersionPins(client, redis_prefix)
            first = await pins.claim({"key-csc@3": "sha256:x", "key-csc@4": "sha256:z"})
            second = await pins.claim({"key-csc@3": "sha256:y"})
            empty = await pins.claim({})
            return first, second, empty
        finally:
            await client.aclose()

    first, second, empty = asyncio.run(claims())
    assert first == {"key-csc@3": "sha256:x", "key-csc@4": "sha256:z"}
    assert second == {"key-csc@3": "sha256:x"} and empty == {}
