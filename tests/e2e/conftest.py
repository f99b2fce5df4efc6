"""End-to-end fixtures: checkpoints on disk, real ``spectator serve`` processes on 127.0.0.1
and a free port, and Redis (skipped when absent, unless SPECTATOR_REQUIRE_SERVICES=1).

Servers run in their own process group, so that stopping one (by its PID, which leads the
group) also stops its uvicorn workers; nothing is ever killed by name.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import redis
import torch
from e2e_helpers import Server, StartServer

from spectator.models import ModelConfig, NormaliserSpec, build_model, save_checkpoint


@pytest.fixture(scope="session")
def e2e_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """key-csc (nav2d size, observes [x, y]) and toggle-emb (toy), weights perturbed."""
    root = tmp_path_factory.mktemp("e2e-models")
    for task, arch, preset, seed in [("key", "csc", "nav2d", 1), ("toggle", "emb", "toy", 2)]:
        gen = np.random.default_rng(seed)
        config = ModelConfig.from_preset(
            arch,  # type: ignore[arg-type]
            preset,
            obs_names=("x", "y"),
            normaliser=NormaliserSpec(
                "zscore", tuple(gen.normal(0, 1, 2)), tuple(gen.uniform(0.5, 2, 2))
            ),
        )
        torch.manual_seed(seed)
        model = build_model(config)
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.3)
        save_checkpoint(model.eval(), root / f"{task}-{arch}" / "v1.safetensors", task=task)
    return root


@pytest.fixture
def start_server(e2e_models: Path, tmp_path: Path) -> Iterator[StartServer]:
    """``start_server(*args, **env)`` → a ready server; every one is stopped after the test."""
    servers: list[Server] = []

    def start(*args: str, wait: bool = True, **env: str) -> Server:
        full_env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        full_env.update({"SPECTATOR_MODELS_DIR": str(e2e_models), "SPECTATOR_POLL_INTERVAL_S": "0"})
        full_env.update({f"SPECTATOR_{k.upper()}": v for k, v in env.items()})
        server = Server(list(args), full_env, tmp_path / f"server-{len(servers)}.log")
        servers.append(server)
        if wait:
            server.wait_ready()
        return server

    yield start
    for server in servers:
        server.stop()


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
    prefix = f"spectator-e2e:{uuid.uuid4().hex[:12]}:"
    yield prefix
    client = redis.Redis.from_url(redis_url)
    keys = list(client.scan_iter(match=f"{prefix}*", count=1000))
    if keys:
        client.delete(*keys)
    client.close()
