"""The Docker files parse and keep their promises (no Docker engine runs here to build them)."""

from __future__ import annotations

from pathlib import Path

import dockerfile
import yaml

ROOT = Path(__file__).resolve().parents[2]


def test_dockerfile_runs_the_server_as_a_non_root_user_with_a_healthcheck() -> None:
    commands = dockerfile.parse_file(str(ROOT / "docker" / "Dockerfile"))
    by_cmd: dict[str, list[tuple[str, ...]]] = {}
    for c in commands:
        by_cmd.setdefault(c.cmd.upper(), []).append(c.value)
    assert by_cmd["FROM"][0][0].startswith("python:3.11")
    assert any("torch==2.13.0" in v[0] and "/cpu" in v[0] for v in by_cmd["RUN"])
    assert by_cmd["USER"][-1][0] not in {"root", "0"}
    assert "/healthz" in " ".join(by_cmd["HEALTHCHECK"][0])
    assert by_cmd["CMD"][-1] == ("spectator", "serve")
    copied = {v[0] for v in by_cmd["COPY"]}
    assert {"models", "service", "spectator"} <= copied


def test_compose_runs_server_with_redis_and_binds_loopback() -> None:
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"server", "redis"} <= set(services)
    server = services["server"]
    assert server["environment"]["SPECTATOR_SESSION_STORE"].startswith("redis://redis:")
    assert all(p.startswith("127.0.0.1:") for p in server["ports"])
    assert "redis" in server["depends_on"]
