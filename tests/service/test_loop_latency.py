"""Large requests leave the event loop answering small ones (hardening round 2, defect 4).

- a 1 MiB ``/v1/rewards`` call's parsing, checks and serialising ran on the event loop
  (only the forward was in a thread), so a one-step request sent meanwhile waited for it:
  against a real ``spectator serve``, a probe beside back-to-back large calls must be
  answered well within one large call's time;
- the pieces that make it so: :func:`json_bytes` writes what ``orjson.dumps`` writes, in
  chunks; observations checked in chunks give the errors the whole array gave.

The server runs in its own process group on a free port and is stopped by its PID.
"""

from __future__ import annotations

import random
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import orjson
import pytest
from service_helpers import ServeProcess

from spectator.models import load_checkpoint
from spectator.service.api.responses import json_bytes
from spectator.service.offload import CHUNK_ROWS
from spectator.service.problem import ProblemError
from spectator.service.served_model import ServedModel

MODEL = "toggle-csc"
DIM = 2


def test_json_bytes_writes_what_orjson_writes() -> None:
    rng = np.random.default_rng(0)
    f32 = np.float32
    n = CHUNK_ROWS
    long = 2 * n + 3
    item = {"session_id": "s", "reward": f32(1), "hidden": rng.random(2).astype(f32)}
    cases = [
        {
            "model": "toggle-csc",
            "version": 1,
            "rewards": [rng.random(long).astype(f32), np.zeros(0, f32), rng.random(3).astype(f32)],
            "returns": [f32(1.5), f32(-0.0), f32(3e38)],
            "hidden": [rng.random((long, 4)).astype(f32), np.zeros((0, 4), f32)],
        },
        {"hidden": [rng.random((int(k), 3)).astype(f32) for k in rng.integers(0, n, 40)]},
        {"hidden": [np.zeros((5, 0), f32), np.zeros((long, 0), f32)]},
        {"items": [item] * 3000},
        [1.0] * (n + 1),
        [],
        {},
        {"é\u2028": [[]], "n": None, "b": True},
        np.zeros(n + 1, f32),
        (1, 2),
    ]
    for content in cases:
        assert json_bytes(content) == orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY)


@pytest.fixture(scope="module")
def served(checkpoint_dir: Path) -> ServedModel:
    return ServedModel.from_checkpoint(load_checkpoint(checkpoint_dir / MODEL / "v1.safetensors"))


def _problem(served: ServedModel, rows: list[list[float]]) -> dict[str, object]:
    with pytest.raises(ProblemError) as info:
        served.observations(rows, "trajectories[0]")
    return info.value.body()


def test_observations_checked_in_chunks_fail_as_the_whole_array_did(served: ServedModel) -> None:
    n = 3 * CHUNK_ROWS + 5
    rows = [[0.5, -0.25]] * n
    x = served.observations(rows)
    assert x.shape == (n, DIM) and x.dtype == np.float32
    # a value not finite early and a row of the wrong length later: the length error wins
    bad = list(rows)
    bad[3] = [float("nan"), 0.0]
    bad[2 * CHUNK_ROWS + 1] = [1.0]
    body = _problem(served, bad)
    assert str(body["type"]).endswith("observation-length")
    assert f"trajectories[0][{2 * CHUNK_ROWS + 1}]:" in str(body["detail"])
    # the first value not finite, counted from the start of all the rows
    bad = list(rows)
    bad[CHUNK_ROWS + 7] = [0.0, float("inf")]
    bad[2 * CHUNK_ROWS + 2] = [float("nan"), 0.0]
    body = _problem(served, bad)
    assert str(body["type"]).endswith("observation-not-finite")
    assert body["at"] == [CHUNK_ROWS + 7, 1]
    assert f"trajectories[0][{CHUNK_ROWS + 7}][1]" in str(body["detail"])


# -- against a real server ----------------------------------------------------------------------
class _Conn:
    """One keep-alive HTTP/1.1 connection, Content-Length framed."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=60)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""

    def post(self, path: str, body: bytes) -> tuple[int, bytes]:
        head = (
            f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        )
        self.sock.sendall(head.encode() + body)
        while b"\r\n\r\n" not in self.buf:
            self._recv()
        raw_head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        lines = raw_head.decode("latin-1").split("\r\n")
        size = next(
            int(v) for k, _, v in (ln.partition(":") for ln in lines[1:])
            if k.strip().lower() == "content-length"
        )  # fmt: skip
        while len(self.buf) < size:
            self._recv()
        out, self.buf = self.buf[:size], self.buf[size:]
        return int(lines[0].split()[1]), out

    def _recv(self) -> None:
        chunk = self.sock.recv(1 << 20)
        assert chunk, "the server closed the connection"
        self.buf += chunk

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="module")
def server(
    checkpoint_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServeProcess]:
    tmp = tmp_path_factory.mktemp("loop-latency-server")
    s = ServeProcess(checkpoint_dir, tmp, SPECTATOR_LOG_LEVEL="warning")
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


def _big_rewards_body(limit: int = 1_000_000) -> bytes:
    """Trajectories of 1,024 steps of float32 decimals, about ``limit`` bytes in all."""
    rng = np.random.default_rng(0)
    one = orjson.dumps(
        rng.normal(0, 1, (1024, DIM)).astype(np.float32), option=orjson.OPT_SERIALIZE_NUMPY
    )
    count = limit // (len(one) + 1)
    return b'{"model":"%s","trajectories":[%s]}' % (MODEL.encode(), b",".join([one] * count))


def _probe_round(port: int, big: bytes) -> tuple[float, float, float]:
    """(a large call alone, the probe's median and 90th percentile beside large calls) in s."""
    conn = _Conn(port)
    alone = []
    for _ in range(3):
        t0 = time.perf_counter()
        status, answer = conn.post("/v1/rewards", big)
        alone.append(time.perf_counter() - t0)
        assert status == 200, answer[:300]
    status, answer = conn.post("/v1/sessions", b'{"model":"%s"}' % MODEL.encode())
    assert status == 201, answer
    sid = orjson.loads(answer)["session_id"]
    stop = threading.Event()
    failures: list[str] = []

    def heavy() -> None:
        c = _Conn(port)
        try:
            while not stop.is_set():
                status, answer = c.post("/v1/rewards", big)
                if status != 200:
                    failures.append(f"{status} {answer[:200]!r}")
                    return
        finally:
            c.close()

    thread = threading.Thread(target=heavy, daemon=True)
    thread.start()
    time.sleep(0.3)
    rng = random.Random(0)
    latencies = []
    try:
        for t in range(60):
            body = b'{"t":%d,"observations":[[0.5,-0.25]]}' % t
            t0 = time.perf_counter()
            status, answer = conn.post(f"/v1/sessions/{sid}/steps", body)
            latencies.append(time.perf_counter() - t0)
            assert status == 200, answer
            time.sleep(rng.uniform(0.002, 0.02))
    finally:
        stop.set()
        thread.join(60)
        conn.close()
    assert not failures, failures
    p50, p90 = (float(np.percentile(latencies, q)) for q in (50, 90))
    return float(np.median(alone)), p50, p90


@pytest.mark.slow
def test_a_one_step_request_is_not_held_behind_a_one_mib_rewards_call(server: ServeProcess) -> None:
    """A probe beside back-to-back 1 MiB ``/v1/rewards`` calls is answered within a small
    part of one call's time (before the fix, the loop parsed, checked and serialised each
    call: the probe's 90th percentile was most of a call). Ratios, retried, for a loaded
    machine."""
    big = _big_rewards_body()
    rounds = []
    for _ in range(3):
        alone, p50, p90 = _probe_round(server.port, big)
        rounds.append((alone, p50, p90))
        if p90 < 0.2 * alone and p50 < 0.1 * alone:
            return
    raise AssertionError(
        "a one-step probe waited behind the large calls: "
        + "; ".join(
            f"call alone {a * 1e3:.1f} ms, probe p50 {m * 1e3:.1f} ms, p90 {q * 1e3:.1f} ms"
            for a, m, q in rounds
        )
    )
