"""Bearer tokens, health and readiness, Prometheus metrics, the OpenAPI docs, settings."""

from __future__ import annotations

import logging

import pytest
from service_helpers import AppFactory

from spectator.service import Settings

TOKEN = "s3cret-token-0123456789"
OTHER = "another-token-abcdefghij"


def test_admin_needs_a_token_when_tokens_are_configured(
    make_client: AppFactory, caplog: pytest.LogCaptureFixture
) -> None:
    client = make_client(api_tokens=[TOKEN, OTHER])
    with caplog.at_level(logging.DEBUG):
        r = client.post("/v1/admin/reload")
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        assert r.headers["content-type"] == "application/problem+json"
        wrong = client.post("/v1/admin/reload", headers={"Authorization": "Bearer nope" + TOKEN})
        assert wrong.status_code == 401 and TOKEN not in wrong.text
        assert (
            client.post("/v1/admin/reload", headers={"Authorization": f"Basic {TOKEN}"}).status_code
            == 401
        )
        for token in (TOKEN, OTHER):
            assert (
                client.post(
                    "/v1/admin/reload", headers={"Authorization": f"Bearer {token}"}
                ).status_code
                == 200
            )
        # Data calls stay open with the default scope.
        assert client.post("/v1/sessions", json={"model": "key-csc"}).status_code == 201
    assert TOKEN not in caplog.text and OTHER not in caplog.text


def test_scope_all_protects_every_v1_call_but_not_health(make_client: AppFactory) -> None:
    client = make_client(api_tokens=TOKEN, auth_scope="all")
    assert client.post("/v1/sessions", json={"model": "key-csc"}).status_code == 401
    assert client.get("/v1/models").status_code == 401
    auth = {"Authorization": f"Bearer {TOKEN}"}
    sid = client.post("/v1/sessions", json={"model": "key-csc"}, headers=auth).json()["session_id"]
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]}
        ).status_code
        == 401
    )
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]}, headers=auth
        ).status_code
        == 200
    )
    assert client.get("/healthz").status_code == 200 and client.get("/readyz").status_code == 200


def test_without_tokens_admin_is_open(client) -> None:
    assert client.post("/v1/admin/reload").status_code == 200


def test_settings_read_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SPECTATOR_API_TOKENS", f"{TOKEN}, {OTHER}")
    monkeypatch.setenv("SPECTATOR_SESSION_TTL_S", "30")
    monkeypatch.setenv("SPECTATOR_SESSION_STORE", "redis://:pw@127.0.0.1:6379/2")
    settings = Settings()
    assert [t.get_secret_value() for t in settings.api_tokens] == [TOKEN, OTHER]
    assert TOKEN not in repr(settings)
    assert settings.session_ttl_s == 30 and settings.uses_redis
    assert settings.redacted_store() == "redis://***@127.0.0.1:6379/2"
    assert settings.host == "127.0.0.1" and settings.max_sessions == 100_000
    assert settings.max_body_bytes == 1 << 20 and settings.session_ttl_s == 30
    with pytest.raises(ValueError, match="session_store"):
        Settings(session_store="postgres://x")
    with pytest.raises(ValueError, match="16 characters"):
        Settings(api_tokens="short")


def test_health_readiness_and_metrics(client) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    ready = client.get("/readyz").json()
    assert ready == {"status": "ready", "models": 5, "versions": 5, "store": "memory"}
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0], [1, 1]]})
    client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0], [1, 1]]})
    client.post("/v1/steps", json={"items": [{"session_id": sid, "t": 2, "observation": [0, 0]}]})
    client.post(f"/v1/sessions/{sid}/steps", json={"t": 9, "observations": [[0, 0]]})
    text = client.get("/metrics").text
    assert "spectator_sessions_active 1.0" in text
    held = [line for line in text.splitlines() if line.startswith("spectator_session_bytes ")]
    assert len(held) == 1 and float(held[0].split()[1]) > 500  # one session, read at scrape
    assert 'spectator_steps_total{model="key-csc"} 3.0' in text
    assert "spectator_step_replays_total 1.0" in text
    assert 'spectator_errors_total{type="step-out-of-order"} 1.0' in text
    assert 'spectator_batch_size_count{kind="vector"} 1.0' in text
    route = 'route="/v1/sessions/{session_id}/steps",status="200"'
    assert f'spectator_http_request_duration_seconds_count{{method="POST",{route}}} 2.0' in text
    assert sid not in text  # ids never become label values
    assert "spectator_models_loaded 5.0" in text


def test_readyz_is_503_until_models_are_loaded(
    make_client: AppFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spectator.service.registry import ModelRegistry

    client = make_client()
    registry: ModelRegistry = client.app.state.spectator.registry  # type: ignore[attr-defined]
    monkeypatch.setattr(registry, "loaded", False)
    r = client.get("/readyz")
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    assert r.json()["type"].endswith("models-loading")
    created = client.post("/v1/sessions", json={"model": "key-csc"})
    assert created.status_code == 503 and created.json()["type"].endswith("models-loading")


def test_the_openapi_document_lists_the_contract(client) -> None:
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for path, method in [
        ("/v1/models", "get"),
        ("/v1/models/{ref}", "get"),
        ("/v1/sessions", "post"),
        ("/v1/sessions/{session_id}/steps", "post"),
        ("/v1/sessions/{session_id}", "delete"),
        ("/v1/steps", "post"),
        ("/v1/rewards", "post"),
        ("/v1/admin/reload", "post"),
        ("/healthz", "get"),
        ("/readyz", "get"),
        ("/metrics", "get"),
    ]:
        assert method in paths[path], path
    created = spec["components"]["schemas"]["SessionCreated"]["properties"]
    assert {"session_id", "model", "version", "hidden", "cell", "t", "expires_at"} <= set(created)
    assert set(spec["components"]["schemas"]["StepResponse"]["properties"]) == {
        "rewards",
        "hidden",
        "cell",
        "t",
    }
    assert {"rewards", "returns", "hidden"} <= set(
        spec["components"]["schemas"]["RewardsResponse"]["properties"]
    )
