"""A ``spectator serve`` of the loop's own, when no ``--server`` is given: :class:`OwnServer`.

It serves the loop's models folder and stores labels in the loop's SQLite file, on
127.0.0.1 and a free port, with polling off (the loop reloads it when it publishes), and
shows the loop's folder on its page (``--loop DIR``: ``/ui#/loops``); it runs in its own
process group and is stopped by its PID, never by name. Its output goes to ``server.log``
in the loop's directory.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

__all__ = ["OwnServer", "serve_command"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_command(port: int, loop: Path | None = None) -> list[str]:
    """The command that starts the server: ``spectator serve --port PORT [--loop DIR]``."""
    cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(port)]
    if loop is not None:
        cmd += ["--loop", str(loop.absolute())]
    return cmd


class OwnServer:
    """``spectator serve --models MODELS [--loop LOOP]`` with ``SPECTATOR_LABEL_STORE=LABELS``;
    ``loop``: the loop's folder, shown on the server's page."""

    def __init__(self, models: Path, labels: str, log: Path, *, loop: Path | None = None) -> None:
        models.mkdir(parents=True, exist_ok=True)
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        env.update(
            SPECTATOR_MODELS_DIR=str(models),
            SPECTATOR_LABEL_STORE=labels,
            SPECTATOR_POLL_INTERVAL_S="0",
            SPECTATOR_SESSION_TTL_S="3600",
        )
        self.command = serve_command(self.port, loop)
        with log.open("ab") as out:
            self.process = subprocess.Popen(
                self.command, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )

    def wait_ready(self, timeout: float = 180.0) -> None:  # a start on a busy machine is slow
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                tail = self.log.read_text(errors="replace")[-2000:]
                raise RuntimeError(
                    f"the loop's server exited with {self.process.returncode}:\n{tail}"
                )
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise RuntimeError(
            f"the loop's server was not ready after {timeout:.0f} s (see {self.log})"
        )

    def stop(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(5)
