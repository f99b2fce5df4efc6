"""What the fault tests share: episodes stepped by the real client in threads, a private
``redis-server`` that a test may stop and start, and a process's resident memory.

Every figure a fault test measures is printed as one ``reliability:`` line (run pytest with
``-s`` to see them); docs/guide/reliability.md quotes them with the command.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import redis
from e2e_helpers import free_port

from spectator.client import RetryPolicy, RewardClient

__all__ = ["Episode", "PrivateRedis", "figure", "rss_mib", "wait_for"]


def figure(scenario: str, **values: object) -> None:
    """Prints a measured figure: ``reliability: <scenario>: key=value, …``."""
    shown = ", ".join(
        f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()
    )
    print(f"\nreliability: {scenario}: {shown}")


def wait_for(condition, timeout: float, every: float = 0.05) -> float:
    """Seconds until ``condition()`` holds; fails after ``timeout``."""
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout:
            raise AssertionError(f"still not true after {timeout} s: {condition}")
        time.sleep(every)
    return time.monotonic() - start


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


class Episode(threading.Thread):
    """One episode of ``observations`` (T, D) stepped one at a time by a :class:`RewardClient`
    that resends through outages (transport errors, 503) and replays a lost session."""

    def __init__(self, url: str, observations: np.ndarray, pause_s: float = 0.01) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.observations = observations
        self.pause_s = pause_s
        self.rewards: list[float] = []
        self.replays = 0  # sessions rebuilt by replaying the episode
        self.resent = 0  # steps whose answer was lost and came back on a resend
        self.error: BaseException | None = None

    def run(self) -> None:
        policy = RetryPolicy(retries=1000, backoff_s=0.02, max_backoff_s=0.1, max_retry_after_s=5)
        try:
            with RewardClient(self.url, retries=policy, timeout=10) as client:
                session = client.session("key-csc")
                for x in self.observations:
                    rebuilt = session.state.replays
                    step = session.step(x)
                    self.rewards.append(float(step.rewards[0]))
                    # Replayed without a rebuild: a resend of a step that had landed.
                    self.resent += step.replayed and session.state.replays == rebuilt
                    time.sleep(self.pause_s)
                self.replays = session.state.replays
                session.close()
        except BaseException as exc:
            self.error = exc

    @property
    def steps(self) -> int:
        return len(self.rewards)

    def result(self, timeout: float = 120.0) -> np.ndarray:
        self.join(timeout)
        assert not self.is_alive(), "an episode did not finish"
        if self.error is not None:
            raise self.error
        return np.asarray(self.rewards, np.float32)


class PrivateRedis:
    """A ``redis-server`` of this test's own, on a free port, without persistence; stopped
    by its own PID."""

    def __init__(self, workdir: Path, password: str | None = None) -> None:
        binary = shutil.which("redis-server")
        if binary is None:
            message = "no redis-server binary on PATH (apt-get install redis-server)"
            if os.environ.get("SPECTATOR_REQUIRE_SERVICES") == "1":
                pytest.fail(message)
            pytest.skip(message)
        self.binary = binary
        self.workdir = workdir
        self.port = free_port()
        self.password = password
        auth = f":{password}@" if password else ""
        self.url = f"redis://{auth}127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> None:
        cmd = [self.binary, "--port", str(self.port), "--bind", "127.0.0.1"]
        cmd += ["--save", "", "--appendonly", "no", "--dir", str(self.workdir)]
        if self.password:
            cmd += ["--requirepass", self.password]
        with (self.workdir / "redis.log").open("ab") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        client = redis.Redis(port=self.port, password=self.password, socket_connect_timeout=0.2)
        wait_for(lambda: self._answers(client), 10)
        client.close()

    @staticmethod
    def _answers(client: redis.Redis) -> bool:
        try:
            return bool(client.ping())
        except redis.RedisError:
            return False

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(10)
        self.proc = None
