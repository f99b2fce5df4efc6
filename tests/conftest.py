"""Shared fixtures: a seeded numpy generator, torch seeded per test, the PostgreSQL URL."""

from __future__ import annotations

import os

import numpy as np
import psycopg
import pytest
import torch


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _seed_torch() -> None:
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def postgres_url() -> str:
    """``SPECTATOR_POSTGRES_URL`` (or the local default) once a server answers there; skips
    the test otherwise, or fails it under ``SPECTATOR_REQUIRE_SERVICES=1`` (CI)."""
    url = os.environ.get("SPECTATOR_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
    try:
        psycopg.connect(url, connect_timeout=2).close()
    except psycopg.Error as exc:
        message = f"no PostgreSQL server answers at {url} ({exc}); set SPECTATOR_POSTGRES_URL"
        if os.environ.get("SPECTATOR_REQUIRE_SERVICES") == "1":
            pytest.fail(message + " (SPECTATOR_REQUIRE_SERVICES=1 makes this a failure)")
        pytest.skip(message)
    return url
