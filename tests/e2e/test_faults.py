"""Faults under load, against real ``spectator serve`` processes on 127.0.0.1:

- the server SIGKILLed while episodes step, restarted on the same port, Redis store: every
  episode continues where it was, with the rewards of an uninterrupted run;
- a private Redis stopped while episodes step and started again (empty): meanwhile every
  answer is a 503 ``store-unavailable`` with ``Retry-After``, never a 500; afterwards the
  server is ready again and the episodes finish exactly (the client replays lost sessions);
- clients that vanish mid-episode (no DELETE, connection dropped): their sessions expire
  and the server's memory does not grow from one wave of them to the next;
- slow clients (bodies trickled byte by byte) and oversized bodies (declared and streamed):
  refused or waited for without holding up the others.

Each prints its figures as ``reliability:`` lines (``pytest -s``). Counts and waits are
bounded; timings are printed, never asserted.
"""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

import e2e_helpers
import httpx
import numpy as np
import pytest
from e2e_helpers import StartServer
from fault_helpers import Episode, PrivateRedis, figure, rss_mib, wait_for

from spectator.models import load_checkpoint

pytestmark = pytest.mark.slow

T = 60
WAVE = 250  # clients that vanish, per wave


def _expected(e2e_models: Path, observations: np.ndarray) -> list[np.ndarray]:
    model = load_checkpoint(e2e_models / "key-csc" / "v1.safetensors").model
    return [p.rewards for p in model.predict(list(observations))]


def _restart_on_same_port(start_server: StartServer, port: int, monkeypatch, **env: str):
    monkeypatch.setattr(e2e_helpers, "free_port", lambda: port)
    return start_server(wait=False, **env)


def test_sigkill_under_load_with_redis_continues_every_episode_exactly(
    start_server: StartServer,
    redis_url: str,
    redis_prefix: str,
    e2e_models: Path,
    rng: np.random.Generator,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    env = {"session_store": redis_url, "redis_prefix": redis_prefix}
    server = start_server(**env)
    observations = rng.uniform(-1, 2, size=(8, T, 2)).astype(np.float32)
    episodes = [Episode(server.url, obs) for obs in observations]
    for e in episodes:
        e.start()
    wait_for(lambda: all(e.steps >= 15 for e in episodes), 60)
    killed_at = time.monotonic()
    server.signal(signal.SIGKILL)  # mid-request for some of the eight
    server.proc.wait(5)
    restarted = _restart_on_same_port(start_server, server.port, monkeypatch, **env)
    restarted.wait_ready()
    back = time.monotonic() - killed_at
    got = [e.result() for e in episodes]
    for rewards, expected in zip(got, _expected(e2e_models, observations), strict=True):
        assert rewards.shape == (T,)
        np.testing.assert_allclose(rewards, expected, atol=1e-6, rtol=1e-6)
    # The sessions lived through it in Redis: none had to be rebuilt by replay.
    assert sum(e.replays for e in episodes) == 0
    resent = sum(e.resent for e in episodes)  # answers lost in the kill, resent: no double step
    figure("sigkill-redis", episodes=len(episodes), steps=T, ready_again_s=back, resent=resent)


def test_redis_stopped_and_started_under_load(
    start_server: StartServer,
    tmp_path: Path,
    e2e_models: Path,
    rng: np.random.Generator,
) -> None:
    private = PrivateRedis(tmp_path)
    try:
        server = start_server(session_store=private.url, redis_prefix="fault:")
        observations = rng.uniform(-1, 2, size=(6, T, 2)).astype(np.float32)
        episodes = [Episode(server.url, obs, pause_s=0.02) for obs in observations]
        for e in episodes:
            e.start()
        wait_for(lambda: all(e.steps >= 10 for e in episodes), 60)
        with httpx.Client(base_url=server.url, timeout=15) as probe:
            sid = probe.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
            private.stop()
            stopped_at = time.monotonic()
            answers = []
            while time.monotonic() - stopped_at < 3:
                t0 = time.monotonic()
                r = probe.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]})
                answers.append((r, time.monotonic() - t0))
                answers.append((probe.get("/readyz"), 0.0))
                answers.append((probe.post("/v1/sessions", json={"model": "key-csc"}), 0.0))
                time.sleep(0.1)
            for r, _ in answers:
                assert r.status_code == 503, r.text
                assert r.headers["content-type"] == "application/problem+json"
                assert r.json()["type"].endswith("store-unavailable")
                assert r.headers["retry-after"] == "1"
                assert "Redis" in r.json()["detail"] and "retry" in r.json()["detail"]
            assert probe.get("/healthz").status_code == 200  # alive, just not ready
            private.start()
            restarted_at = time.monotonic()
            ready = wait_for(lambda: probe.get("/readyz").status_code == 200, 30)
            created = probe.post("/v1/sessions", json={"model": "key-csc"})
            assert created.status_code == 201
            # Redis came back empty: the old session is gone, and says how to recover.
            lost = probe.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0, 0]]})
            assert lost.status_code == 404 and "replay" in lost.json()["detail"]
        got = [e.result() for e in episodes]
        for rewards, expected in zip(got, _expected(e2e_models, observations), strict=True):
            np.testing.assert_allclose(rewards, expected, atol=1e-6, rtol=1e-6)
        replays = sum(e.replays for e in episodes)
        assert replays >= 1  # their sessions were lost with Redis' memory, and rebuilt
        slowest = max(seconds for _, seconds in answers)
        figure(
            "redis-stop-start",
            answers_while_down=len(answers),
            all_503=True,
            slowest_503_s=slowest,
            ready_after_restart_s=ready,
            down_s=restarted_at - stopped_at,
            episodes_exact=len(episodes),
            replays=replays,
        )
    finally:
        private.stop()


def _metric(client: httpx.Client, name: str) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"no metric {name}")


def test_clients_that_vanish_mid_episode_leave_nothing_behind(start_server: StartServer) -> None:
    server = start_server(session_ttl_s="1")
    with httpx.Client(base_url=server.url, timeout=15) as client:
        pid = client.get("/healthz").json()["pid"]
        rss = [rss_mib(pid)]
        for _wave in range(3):
            for _ in range(WAVE):
                # Each client opens a session, steps it a little, and vanishes: no DELETE,
                # and its own connection closed mid-way.
                with httpx.Client(base_url=server.url, timeout=15) as gone:
                    sid = gone.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
                    body = {"t": 0, "observations": [[0.1, 0.2]] * 8}
                    assert gone.post(f"/v1/sessions/{sid}/steps", json=body).status_code == 200
                # Some vanish in the middle of a request: half a body, then the socket shuts.
                with _raw(server.port) as half:
                    half.sendall(
                        f"POST /v1/sessions/{sid}/steps HTTP/1.1\r\nHost: x\r\n"
                        "Content-Type: application/json\r\nContent-Length: 40\r\n\r\n"
                        '{"t":1,"obs'.encode()
                    )
            assert _metric(client, "spectator_sessions_active") > 0
            expired = wait_for(lambda: _metric(client, "spectator_sessions_active") == 0, 30)
            rss.append(rss_mib(pid))
    # The first wave warms allocator pools; later waves must not add to them.
    assert rss[3] - rss[1] < 8, rss
    figure(
        "vanishing-clients",
        waves=3,
        sessions_per_wave=WAVE,
        expired_within_s=expired,
        rss_mib=" → ".join(f"{v:.0f}" for v in rss),
    )


def _raw(port: int) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=10)


def test_slow_clients_and_oversized_bodies_hold_up_no_one(start_server: StartServer) -> None:
    server = start_server(max_body_bytes="4096")
    with httpx.Client(base_url=server.url, timeout=15) as client:
        pid = client.get("/healthz").json()["pid"]
        rss_before = rss_mib(pid)
        sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
        body = b'{"t":0,"observations":[[0.1,0.2]]}'
        slow = []
        for _ in range(50):  # send the head and half the body, then stall
            s = _raw(server.port)
            s.sendall(
                f"POST /v1/sessions/{sid}/steps HTTP/1.1\r\nHost: x\r\nContent-Type: "
                f"application/json\r\nContent-Length: {len(body)}\r\n\r\n".encode()
                + body[:10]
            )
            slow.append(s)
        # A declared length far over the limit is refused before a byte of it is read.
        huge = _raw(server.port)
        huge.sendall(
            b"POST /v1/rewards HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 10000000000\r\n\r\n"
        )
        assert huge.recv(4096).startswith(b"HTTP/1.1 413")
        huge.close()
        # A chunked body that never declares its length is cut off at the limit.
        streamed = client.post(
            "/v1/rewards",
            content=(b" " * 1024 for _ in range(1000)),
            headers={"content-type": "application/json"},
        )
        assert streamed.status_code == 413
        # Meanwhile others are served, one after another.
        t0 = time.monotonic()
        for t in range(50):
            r = client.post(
                f"/v1/sessions/{sid}/steps", json={"t": t, "observations": [[0.1, 0.2]]}
            )
            assert r.status_code == 200, r.text
        others_s = time.monotonic() - t0
        # The slow ones finish their bodies at last and are answered: t = 50 is next, so
        # each of them is 409 out-of-order, not lost.
        for s in slow:
            s.sendall(body[10:])
        statuses = [s.recv(4096)[9:12] for s in slow]
        for s in slow:
            s.close()
        assert set(statuses) == {b"409"}, statuses
        growth = rss_mib(pid) - rss_before
        assert growth < 32, growth  # nothing of the 10 GB body was buffered
    figure(
        "slow-and-oversized",
        slow_connections=len(slow),
        others_50_steps_s=others_s,
        declared_10GB="413 before reading",
        streamed_1MB_over_4KiB="413",
        rss_growth_mib=growth,
    )
