"""Helpers the service tests import: tiny perturbed models, the architectures, a fake clock,
a ``spectator serve`` process on a free port."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.models import MILRewardModel, ModelConfig, NormaliserSpec, build_model

__all__ = ["ARCHS", "AppFactory", "FakeClock", "make_model"]

#: ``make_client(clock=None, **settings) -> TestClient`` (the conftest fixture).
AppFactory = Callable[..., Any]

ARCHS = ("isnn", "emb", "ins", "csc")


def make_model(
    arch: str, preset: str = "toy", seed: int = 0, obs_names: tuple[str, ...] = ()
) -> MILRewardModel:
    """A model with every parameter perturbed (h0, c0 too), so nothing holds by accident."""
    gen = np.random.default_rng(seed)
    dim = 2 if preset != "lunar" else 8
    config = ModelConfig.from_preset(
        arch,  # type: ignore[arg-type]
        preset,
        obs_names=obs_names or tuple(f"x{i}" for i in range(dim)),
        normaliser=NormaliserSpec(
            "zscore",
            tuple(gen.normal(0, 1, dim).tolist()),
            tuple(gen.uniform(0.5, 2, dim).tolist()),
        ),
    )
    torch.manual_seed(seed)
    model = build_model(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    return model.eval()


class FakeClock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1_700_000_000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def free_port() -> int:
    """A TCP port on 127.0.0.1 nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    """``spectator serve`` in its own process group on a free port, its output in ``tmp``;
    stopped by its PID (its group), never by name. ``env`` adds ``SPECTATOR_*`` settings
    to the defaults (the models folder, polling off, a label store in ``tmp``)."""

    def __init__(self, models: Path, tmp: Path, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = tmp / "server.log"
        environ = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        environ.update(
            SPECTATOR_MODELS_DIR=str(models),
            SPECTATOR_POLL_INTERVAL_S="0",
            SPECTATOR_LABEL_STORE=f"sqlite:///{tmp / 'labels.sqlite'}",
            **env,
        )
        cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(self.port)]
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(
                cmd, cwd=tmp, env=environ, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until ``GET /readyz`` answers 200 (asked over a raw socket)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited:\n{self.output()}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=1) as s:
                    s.sendall(b"GET /readyz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
                    if s.recv(64).startswith(b"HTTP/1.1 200"):
                        return
            except OSError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"server not ready:\n{self.output()}")

    def output(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)  # the group our child leads
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)


def counters(app: Any) -> list[str]:
    """An app's metrics samples, sorted, but the latency histograms' and the sessions-created
    counter (tests that compare twin apps create their sessions apart)."""
    text = app.state.spectator.metrics.render().decode()
    return sorted(
        line
        for line in text.splitlines()
        if not line.startswith("#")
        and "_bucket{" not in line
        and not line.startswith("spectator_http_request_duration_seconds_sum")
        and not line.startswith("spectator_sessions_created")
    )
