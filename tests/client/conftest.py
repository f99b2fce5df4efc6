"""Client fixtures: tiny checkpoints on disk, the real app under Starlette's TestClient, and
clients pointed at it (directly, or through a recording :class:`Forwarder` transport)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import pytest
from client_helpers import FAST_RETRIES, AppFactory, FakeClock, Forwarder, write_checkpoints

from spectator.client import RewardClient
from spectator.service import Settings, create_app

with warnings.catch_warnings():
    # Starlette asks for httpx2; the project standardises on httpx.
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient


@pytest.fixture(scope="session")
def client_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoints(tmp_path_factory.mktemp("client-models"))


@pytest.fixture(scope="session")
def key_csc(client_models: Path) -> Path:
    return client_models / "key-csc" / "v1.safetensors"


@pytest.fixture
def app_settings(client_models: Path, tmp_path: Path) -> dict[str, Any]:
    """Settings for a test app: the tiny checkpoints, labels in a temporary SQLite file."""
    return {
        "models_dir": client_models,
        "poll_interval_s": 0,
        "label_store": f"sqlite:///{tmp_path / 'labels.sqlite'}",
    }


@pytest.fixture
def make_app(app_settings: dict[str, Any]) -> Iterator[AppFactory]:
    """``make_app(clock=None, **settings)`` → the real app under a ready TestClient."""
    with ExitStack() as stack:

        def factory(clock: Callable[[], float] | None = None, **overrides: Any) -> TestClient:
            values = app_settings | overrides
            app = create_app(Settings(**values), clock=clock or time.time)
            test_client = stack.enter_context(TestClient(app))
            deadline = time.monotonic() + 30
            while test_client.get("/readyz").status_code != 200:
                assert time.monotonic() < deadline, test_client.get("/readyz").text
                time.sleep(0.01)
            return test_client

        yield factory


@pytest.fixture
def app(make_app: AppFactory) -> TestClient:
    return make_app()


@pytest.fixture
def forwarder(app: TestClient) -> Forwarder:
    return Forwarder(app)


@pytest.fixture
def reward_client(forwarder: Forwarder) -> Iterator[RewardClient]:
    """A RewardClient whose every request reaches the real app through ``forwarder``."""
    client = RewardClient(
        "http://spectator.test", transport=httpx.MockTransport(forwarder), retries=FAST_RETRIES
    )
    yield client
    client.close()


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()
