"""The model registry: layout, versions, polling and reload, pinning, bad files."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import AppFactory, make_model

from spectator.models import load_checkpoint, save_checkpoint
from spectator.service.registry import ModelRegistry


@pytest.fixture
def models_dir(tmp_path: Path, checkpoint_dir: Path) -> Path:
    root = tmp_path / "models"
    shutil.copytree(checkpoint_dir / "key-csc", root / "key-csc")
    return root


def test_names_and_versions_come_from_the_metadata_at_any_depth(tmp_path: Path) -> None:
    save_checkpoint(
        make_model("ins", seed=1),
        tmp_path / "a" / "b" / "whatever.safetensors",
        task="push_switch",
        version=3,
    )
    save_checkpoint(make_model("emb", seed=2), tmp_path / "flat.safetensors", task="dial")
    save_checkpoint(
        make_model("emb", seed=3), tmp_path / ".hidden" / "x.safetensors", task="hidden"
    )
    (tmp_path / "notes.pt").write_bytes(b"\x80\x04K\x01.")
    registry = ModelRegistry(tmp_path)
    report = registry.scan()
    assert registry.names() == ["dial-emb", "push_switch-ins"]
    assert sorted(report.added) == ["dial-emb@1", "push_switch-ins@3"]
    assert registry.latest("push_switch-ins").version == 3  # type: ignore[union-attr]
    assert not report.errors


def test_bad_files_are_skipped_and_reported_the_rest_served(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    good = tmp_path / "key-csc" / "v1.safetensors"
    save_checkpoint(make_model("csc"), good, task="key")
    bad = tmp_path / "key-csc" / "v2.safetensors"
    save_checkpoint(make_model("csc", seed=5), bad, task="key", version=2)
    blob = bytearray(bad.read_bytes())
    blob[-1] ^= 0xFF
    bad.write_bytes(bytes(blob))
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint at all")
    save_checkpoint(make_model("csc"), tmp_path / "Bad-Name.safetensors", task="Bad Name")
    with caplog.at_level(logging.WARNING, logger="spectator.service.registry"):
        report = ModelRegistry(tmp_path).scan()
    assert report.added == ["key-csc@1"]
    assert set(report.errors) == {
        str(bad),
        str(tmp_path / "junk.safetensors"),
        str(tmp_path / "Bad-Name.safetensors"),
    }
    assert "integrity" in report.errors[str(bad)]
    assert str(bad) in caplog.text


def test_an_empty_or_missing_directory_starts_and_says_so(
    make_client: AppFactory, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="spectator.service.api.app"):
        client = make_client(models_dir=tmp_path)
        ready = client.get("/readyz").json()
        assert (
            ready["status"] == "ready"
            and ready["models"] == 0
            and "no checkpoints" in ready["warning"]
        )
        assert client.get("/v1/models").json()["models"] == []
        make_client(models_dir=tmp_path / "missing")
    assert "no checkpoints under" in caplog.text and "does not exist" in caplog.text


def test_listing_and_details(make_client: AppFactory, models_dir: Path) -> None:
    save_checkpoint(
        make_model("csc", "nav2d", seed=9, obs_names=("x", "y")),
        models_dir / "key-csc" / "v2.safetensors",
        task="key",
        version=2,
        metrics={"test_return_mse": 0.25},
    )
    client = make_client(models_dir=models_dir)
    listed = client.get("/v1/models").json()["models"]
    assert [(m["name"], m["versions"], m["latest"]) for m in listed] == [("key-csc", [1, 2], 2)]
    assert listed[0]["obs_names"] == ["x", "y"] and listed[0]["hidden_size"] == 2
    assert listed[0]["metrics"] == {"test_return_mse": 0.25}
    detail = client.get("/v1/models/key-csc").json()
    assert [v["version"] for v in detail["versions"]] == [1, 2]
    assert detail["versions"][1]["content_hash"].startswith("sha256:")
    one = client.get("/v1/models/key-csc@1").json()
    assert [v["version"] for v in one["versions"]] == [1] and one["latest"] == 2


def _rewards(client: TestClient, sid: str, t: int, obs: np.ndarray) -> list[float]:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": obs.tolist()})
    assert r.status_code == 200, r.text
    return r.json()["rewards"]


def test_reload_serves_a_new_version_to_new_sessions_only(
    make_client: AppFactory, models_dir: Path, rng: np.random.Generator
) -> None:
    client = make_client(models_dir=models_dir)
    old = client.post("/v1/sessions", json={"model": "key-csc"}).json()
    assert old["version"] == 1
    obs = rng.uniform(size=(6, 2)).astype(np.float32)
    first = _rewards(client, old["session_id"], 0, obs[:3])

    v2 = models_dir / "key-csc" / "v2.safetensors"
    save_checkpoint(
        make_model("csc", "nav2d", seed=42, obs_names=("x", "y")), v2, task="key", version=2
    )
    report = client.post("/v1/admin/reload").json()
    assert report["added"] == ["key-csc@2"] and report["versions"] == 2
    new = client.post("/v1/sessions", json={"model": "key-csc"}).json()
    assert new["version"] == 2

    later = _rewards(client, old["session_id"], 3, obs[3:])
    expected_v1 = load_checkpoint(models_dir / "key-csc" / "v1.safetensors").model.predict([obs])[0]
    np.testing.assert_allclose(first + later, expected_v1.rewards, atol=1e-6, rtol=1e-6)
    expected_v2 = load_checkpoint(v2).model.predict([obs])[0]
    np.testing.assert_allclose(
        _rewards(client, new["session_id"], 0, obs), expected_v2.rewards, atol=1e-6, rtol=1e-6
    )
    assert not np.allclose(expected_v1.rewards, expected_v2.rewards)


def test_polling_finds_new_versions(make_client: AppFactory, models_dir: Path) -> None:
    client = make_client(models_dir=models_dir, poll_interval_s=0.05)
    save_checkpoint(
        make_model("ins", seed=3), models_dir / "dial-ins" / "v1.safetensors", task="dial"
    )
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        if "dial-ins" in [m["name"] for m in client.get("/v1/models").json()["models"]]:
            break
        time.sleep(0.02)
    else:
        raise AssertionError("the poll never found dial-ins")


def test_a_version_never_changes_and_a_retired_one_keeps_its_sessions(
    make_client: AppFactory, models_dir: Path
) -> None:
    client = make_client(models_dir=models_dir)
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    before = client.get("/v1/models/key-csc@1").json()["versions"][0]["content_hash"]
    # Other weights under the same name and version: refused, the loaded one stays.
    save_checkpoint(
        make_model("csc", "nav2d", seed=11, obs_names=("x", "y")),
        models_dir / "copy" / "v1.safetensors",
        task="key",
    )
    report = client.post("/v1/admin/reload").json()
    assert any("a version never changes" in e for e in report["errors"].values())
    assert client.get("/v1/models/key-csc@1").json()["versions"][0]["content_hash"] == before

    shutil.rmtree(models_dir)
    report = client.post("/v1/admin/reload").json()
    assert report["retired"] == ["key-csc@1"] and report["versions"] == 0
    assert client.post("/v1/sessions", json={"model": "key-csc"}).status_code == 404
    r = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.1, 0.2]]})
    assert r.status_code == 200, r.text
