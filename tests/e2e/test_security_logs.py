"""No secret reaches a real server's log: API tokens (right, wrong, on every kind of call),
the Redis password and the label database's password, with the access log on and every
logger at DEBUG, through errors and a store outage too."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest
from e2e_helpers import StartServer
from fault_helpers import PrivateRedis

pytestmark = pytest.mark.slow

TOKEN = "tok-right-0123456789abcdef"
WRONG = "tok-wrong-0123456789abcdef"
REDIS_PASSWORD = "redis-pw-9f8e7d6c5b4a"
PG_PASSWORD = "pg-pw-1a2b3c4d5e6f"


def test_no_token_or_password_is_ever_logged(start_server: StartServer, tmp_path: Path) -> None:
    private = PrivateRedis(tmp_path, password=REDIS_PASSWORD)
    try:
        server = start_server(
            session_store=private.url,
            api_tokens=TOKEN,
            auth_scope="all",
            log_level="debug",
            access_log="true",
            # Unreachable on purpose: label calls fail, and their errors are logged.
            label_store=f"postgresql://postgres:{PG_PASSWORD}@127.0.0.1:1/test",
        )
        right = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(base_url=server.url, timeout=15) as client:
            for headers in ({}, {"Authorization": f"Bearer {WRONG}"}, {"Authorization": TOKEN}):
                assert client.get("/v1/models", headers=headers).status_code == 401
            sid = client.post("/v1/sessions", json={"model": "key-csc"}, headers=right).json()[
                "session_id"
            ]
            body = {"t": 0, "observations": [[0.1, 0.2]]}
            assert client.post(f"/v1/sessions/{sid}/steps", json=body, headers=right).is_success
            bad = {"t": 5, "observations": [[0.1, 0.2]]}
            assert (
                client.post(f"/v1/sessions/{sid}/steps", json=bad, headers=right).status_code == 409
            )
            label = {"model": "key-csc", "observations": [[0.1, 0.2]], "return": 1.0}
            assert client.post("/v1/labels", json=label, headers=right).status_code == 503
            assert client.post("/v1/admin/reload", headers=right).status_code == 200
            private.stop()  # the store's errors are logged too
            assert client.get(f"/v1/sessions/{sid}", headers=right).status_code == 503
            assert client.get("/readyz").status_code == 503
            time.sleep(0.5)  # let the log lines land
    finally:
        private.stop()
    server.stop()
    log = server.log.read_text(errors="replace")
    assert "GET /v1/models" in log and "DEBUG" in log.upper()  # the log is the verbose one
    assert "redis://***@127.0.0.1" in log
    for secret in (TOKEN, WRONG, REDIS_PASSWORD, PG_PASSWORD):
        assert secret not in log, f"{secret} is in the server log"
