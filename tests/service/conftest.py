"""Service fixtures: tiny checkpoints on disk, apps under TestClient, a fake clock, Redis.

Redis tests read ``SPECTATOR_REDIS_URL`` (default redis://127.0.0.1:6379/0) and skip when no
server answers, unless ``SPECTATOR_REQUIRE_SERVICES=1``, which turns the skip into a
failure. Each Redis test gets its own random key prefix and deletes its keys afterwards.
"""

from __future__ import annotations

import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
import redis
from service_helpers import ARCHS, FakeClock, make_model

from spectator.models import save_checkpoint
from spectator.service import Settings, create_app

with warnings.catch_warnings():
    # Starlette asks for httpx2; the project standardises on httpx.
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient


@pytest.fixture(scope="session")
def checkpoint_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """toggle-<arch> v1 for every arch, and key-csc (nav2d size, observes [x, y]) v1."""
    root = tmp_path_factory.mktemp("checkpoints")
    for i, arch in enumerate(ARCHS):
        save_checkpoint(
            make_model(arch, seed=i), root / f"toggle-{arch}" / "v1.safetensors", task="toggle"
        )
    save_checkpoint(
        make_model("csc", "nav2d", seed=7, obs_names=("x", "y")),
        root / "key-csc" / "v1.safetensors",
        task="key",
    )
    return root


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


def wait_ready(client: TestClient, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if client.get("/readyz").status_code == 200:
            return
        time.sleep(0.01)
    raise AssertionError(f"not ready: {client.get('/readyz').text}")


AppFactory = Callable[..., TestClient]


@pytest.fixture
def make_client(checkpoint_dir: Path) -> Iterator[AppFactory]:
    """``make_client(clock=None, wait=True, **settings)`` → a TestClient (ready, unless
    ``wait=False``), closed after the test."""
    with ExitStack() as stack:

        def factory(
            clock: Callable[[], float] | None = None, wait: bool = True, **overrides: Any
        ) -> TestClient:
            values: dict[str, Any] = {"models_dir": checkpoint_dir, "poll_interval_s": 0}
            values.update(overrides)
            app = create_app(Settings(**values), clock=clock or time.time)
            client = stack.enter_context(TestClient(app))
            if wait:
                wait_ready(client)
            return client

        yield factory


@pytest.fixture
def client(make_client: AppFactory) -> TestClient:
    return make_client()


# -- Redis ------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def redis_url() -> str:
    url = os.environ.get("SPECTATOR_REDIS_URL", "redis://127.0.0.1:6379/0")
    try:
        redis.Redis.from_url(url, socket_connect_timeout=1, socket_timeout=1).ping()
    except (redis.RedisError, OSError) as exc:
        message = f"no Redis server answers at {url} ({exc}); set SPECTATOR_REDIS_URL"
        if os.environ.get("SPECTATOR_REQUIRE_SERVICES") == "1":
            pytest.fail(message + " (SPECTATOR_REQUIRE_SERVICES=1 makes this a failure)")
        pytest.skip(message)
    return url


@pytest.fixture
def redis_prefix(redis_url: str) -> Iterator[str]:
    """A fresh key prefix; every key under it is deleted after the test."""
    prefix = f"spectator-test:{uuid.uuid4().hex[:12]}:"
    yield prefix
    client = redis.Redis.from_url(redis_url)
    keys = list(client.scan_iter(match=f"{prefix}*", count=1000))
    if keys:
        client.delete(*keys)
    client.close()
