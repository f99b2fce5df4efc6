"""Security checks over the whole API: tokens wherever they are configured, model names
that try paths, and checkpoints whose content hash does not match.

Per-route token behaviour (admin, scope ``all``, label writes) is in
``test_service_auth_health.py`` and ``test_labels.py``; here every operation of the OpenAPI
document is tried, so a route added later without its check fails this test. That tokens
never reach the logs of a real server is ``tests/e2e/test_security_logs.py``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service_helpers import AppFactory, make_model

from spectator.models import save_checkpoint

TOKEN = "s3cret-token-0123456789"
OPEN = {"/healthz", "/readyz", "/metrics"}  # for load balancers and scrapers
ADMIN = {
    "/v1/admin/reload",
    "/v1/labels",
    "/v1/sessions/{session_id}/label",
    "/v1/episodes",
    "/v1/preferences",
    "/v1/ratings",
    "/v1/tasks/{name}/scale",
    "/ui/session",  # the login check of the page at /ui (docs/guide/ui.md)
}
# Paths whose reads are data calls but whose writes need a token.
ADMIN_WRITES = {("post", "/v1/tasks")}


def _operations(client: TestClient) -> list[tuple[str, str]]:
    document = client.get("/openapi.json").json()
    return [(method, path) for path, item in document["paths"].items() for method in item]


def _call(client: TestClient, method: str, path: str, headers: dict[str, str]):
    concrete = (
        path.replace("{session_id}", "abcdefghijklmnop")
        .replace("{ref}", "key-csc")
        .replace("{episode_id}", "ep-1")
    )
    body = {"json": {}} if method in ("post", "put", "patch") else {}
    return client.request(method.upper(), concrete, headers=headers, **body)


@pytest.mark.parametrize("scope", ["admin", "all"])
def test_every_operation_needs_a_token_where_configured(
    make_client: AppFactory, scope: str
) -> None:
    client = make_client(api_tokens=TOKEN, auth_scope=scope)
    operations = _operations(client)
    assert len(operations) >= 16
    for method, path in operations:
        needs = (
            path in ADMIN
            or (method, path) in ADMIN_WRITES
            or (scope == "all" and path.startswith("/v1/"))
        )
        r = _call(client, method, path, {})
        assert (r.status_code == 401) == needs, (method, path, r.status_code, r.text)
        if needs:
            assert r.headers["www-authenticate"].startswith("Bearer")
            wrong = _call(client, method, path, {"Authorization": f"Bearer {TOKEN[:-1]}x"})
            assert wrong.status_code == 401 and TOKEN not in wrong.text
            right = _call(client, method, path, {"Authorization": f"Bearer {TOKEN}"})
            assert right.status_code != 401, (method, path)


@pytest.mark.parametrize(
    "ref",
    [
        "..%2F..%2Fetc%2Fpasswd",
        "%2e%2e%2fkey-csc",
        "key-csc%2F..%2F..%2Fx-csc",
        "key-csc%00",
        "..%5Ckey-csc",
        "~root-csc",
        "key-csc@1%2F..",
        "%2Fetc%2Fpasswd-csc",
    ],
)
def test_model_names_that_try_paths_are_refused_everywhere(client: TestClient, ref: str) -> None:
    from urllib.parse import unquote

    r = client.get(f"/v1/models/{ref}")
    assert r.status_code in (404, 422) and r.headers["content-type"] == "application/problem+json"
    assert "root:" not in r.text  # nothing of /etc/passwd, whatever the answer
    name = unquote(ref)
    for path, body in [
        ("/v1/sessions", {"model": name}),
        ("/v1/rewards", {"model": name, "trajectories": []}),
        ("/v1/labels", {"model": name, "observations": [[0, 0]], "return": 1.0}),
    ]:
        r = client.post(path, json=body)
        assert r.status_code == 422 and r.json()["type"].endswith("invalid-model-name"), r.text


def _tamper(path: Path, old: bytes, new: bytes) -> None:
    blob = path.read_bytes()
    assert old in blob
    path.write_bytes(blob.replace(old, new, 1))


def _flip_a_weight(path: Path) -> None:
    blob = bytearray(path.read_bytes())
    header = int.from_bytes(blob[:8], "little")
    middle = 8 + header + (len(blob) - 8 - header) // 2  # inside the tensor data
    blob[middle] ^= 0x01
    path.write_bytes(bytes(blob))


def test_a_checkpoint_whose_hash_does_not_match_is_refused(
    make_client: AppFactory, tmp_path: Path
) -> None:
    models = tmp_path / "models"
    good = models / "key-csc" / "v1.safetensors"
    save_checkpoint(make_model("csc", "nav2d", seed=7, obs_names=("x", "y")), good, task="key")
    client = make_client(models_dir=models)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for version, tamper in [
        (2, _flip_a_weight),  # one bit of one weight
        (3, lambda p: _tamper(p, b'\\"key\\"', b'\\"kez\\"')),  # the metadata (its task name)
    ]:
        path = models / "key-csc" / f"v{version}.safetensors"
        save_checkpoint(
            make_model("csc", "nav2d", seed=version, obs_names=("x", "y")),
            path,
            task="key",
            version=version,
        )
        tamper(path)
    # An honest copy of v1 under another file name is no threat: it is v1 again.
    shutil.copy(good, models / "key-csc" / "copy.safetensors")
    report = client.post("/v1/admin/reload", headers=auth).json()
    errors = {Path(p).name: e for p, e in report["errors"].items()}
    assert set(errors) == {"v2.safetensors", "v3.safetensors"}
    assert all("integrity" in e or "hash" in e for e in errors.values()), errors
    assert client.get("/v1/models/key-csc").json()["latest"] == 1
    for ref in ("key-csc@2", "key-csc@3", "kez-csc"):
        assert client.post("/v1/sessions", json={"model": ref}).status_code == 404
