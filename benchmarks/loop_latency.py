"""A one-step probe's latency while other clients send the largest requests the service takes.

Run: ``python -m benchmarks.loop_latency`` (about two minutes); ``--before DIR`` also runs
every case against the server of another source tree first (about three minutes more: a
``git worktree`` of the code before a change, its ``build/namespace`` built by
``scripts/namespace_tree.py``);
``--quick`` runs fewer probes and writes nothing. Writes the ``loop_latency`` section of
docs/guide/reliability.md ("Event loop under large requests").

Each server is ``spectator serve`` (one worker, the memory store, the shipped checkpoints),
started as a subprocess on a free port, pinned to CPU 0, and stopped by its PID; the clients
run in spawned processes pinned to the other CPUs. For each heavy kind, three client
processes each send the largest legal request of that kind in a loop over one keep-alive
connection, while the probe steps its own session by one observation at a time (a short,
random pause between probes, so that they land anywhere in the heavy requests' work):

- ``session steps``: ``POST /v1/sessions/{id}/steps`` with ``SPECTATOR_MAX_STEPS_PER_REQUEST``
  (1,024) observations;
- ``vector steps``: ``POST /v1/steps`` with ``SPECTATOR_MAX_ITEMS_PER_REQUEST`` (1,024) items,
  one session each;
- ``/v1/rewards``: trajectories of 1,024 steps filling ``SPECTATOR_MAX_BODY_BYTES`` (1 MiB).

All on ``lunar_lander-csc`` (8 observations a step), observations as float32's shortest
decimals. A baseline runs the probe with no heavy client. The table gives the probe's p50,
p99 and max over its probes and the heavy clients' requests per second together. Besides
the code before the change (``--before``) and ``spectator serve`` as shipped, the current
code is also run under plain ``uvicorn --factory spectator.service.api.app:create_app``,
which keeps Python's 5 ms switch interval and does not freeze the start-up objects out of
the garbage collector (``spectator serve``'s worker factory does both): the share of the
change that is those two.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from benchmarks.report import machine_line, markdown_table, write_section

__all__ = ["main", "run_case"]

ROOT = Path(__file__).resolve().parents[1]
RELIABILITY_MD = ROOT / "docs" / "guide" / "reliability.md"
MODELS = ROOT / "models" / "checkpoints"
MODEL = "lunar_lander-csc"
DIM = 8
HEAVY_CLIENTS = 3
KINDS = ("none", "session steps", "vector steps", "/v1/rewards")


# -- a minimal blocking HTTP/1.1 client ---------------------------------------------------------
class _Conn:
    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=120)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""

    def post(self, path: str, body: bytes) -> tuple[int, bytes]:
        head = (
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode()
        self.sock.sendall(head + body)
        while b"\r\n\r\n" not in self.buf:
            self._recv()
        head_bytes, _, self.buf = self.buf.partition(b"\r\n\r\n")
        lines = head_bytes.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        size = 0
        for line in lines[1:]:
            key, _, value = line.partition(":")
            if key.strip().lower() == "content-length":
                size = int(value)
        while len(self.buf) < size:
            self._recv()
        out, self.buf = self.buf[:size], self.buf[size:]
        return status, out

    def _recv(self) -> None:
        chunk = self.sock.recv(1 << 20)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        self.buf += chunk

    def session(self) -> str:
        status, body = self.post("/v1/sessions", orjson.dumps({"model": MODEL}))
        if status != 201:
            raise RuntimeError(f"create: {status} {body[:200]!r}")
        return str(orjson.loads(body)["session_id"])


def _observations(n: int, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    return orjson.dumps(
        rng.normal(0, 1, (n, DIM)).astype(np.float32), option=orjson.OPT_SERIALIZE_NUMPY
    )


def _rewards_body(limit: int, seed: int) -> bytes:
    """Trajectories of 1,024 steps (the last shorter), as many as fit ``limit`` bytes."""
    rng = np.random.default_rng(seed)
    trajectories: list[Any] = []
    while True:
        more = [*trajectories, rng.normal(0, 1, (1024, DIM)).astype(np.float32)]
        body = orjson.dumps(
            {"model": MODEL, "trajectories": more}, option=orjson.OPT_SERIALIZE_NUMPY
        )
        if len(body) > limit:
            break
        trajectories = more
    # fill the rest with a shorter trajectory
    lo, hi = 0, 1024
    extra = rng.normal(0, 1, (1024, DIM)).astype(np.float32)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        body = orjson.dumps(
            {"model": MODEL, "trajectories": [*trajectories, extra[:mid]]},
            option=orjson.OPT_SERIALIZE_NUMPY,
        )
        if len(body) <= limit:
            lo = mid
        else:
            hi = mid - 1
    return orjson.dumps(
        {"model": MODEL, "trajectories": [*trajectories, extra[:lo]]},
        option=orjson.OPT_SERIALIZE_NUMPY,
    )


def _pin(cpus: set[int]) -> None:
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, cpus)


def _client_cpus() -> set[int]:
    cpus = set(range(os.cpu_count() or 1))
    return cpus - {0} or cpus


def _heavy(
    kind: str, port: int, limit: int, seed: int, go: Any, stop: Any, ready: Any, done: Any
) -> None:
    """One heavy client: the largest request of ``kind``, in a loop until ``stop``."""
    from spectator.service.settings import Settings

    _pin(_client_cpus())
    settings = Settings()
    steps, items_ = settings.max_steps_per_request, settings.max_items_per_request
    conn = _Conn(port)
    if kind == "session steps":
        sid = conn.session()
        obs = _observations(steps, seed)
        path = f"/v1/sessions/{sid}/steps"

        def body(t: int) -> bytes:
            return b'{"t":%d,"observations":%s}' % (t * steps, obs)
    elif kind == "vector steps":
        sids = [conn.session() for _ in range(items_)]
        rows = orjson.loads(_observations(items_, seed))
        items = [(s.encode(), orjson.dumps(r)) for s, r in zip(sids, rows, strict=True)]
        path = "/v1/steps"

        def body(t: int) -> bytes:
            parts = [b'{"session_id":"%s","t":%d,"observation":%s}' % (s, t, o) for s, o in items]
            return b'{"items":[' + b",".join(parts) + b"]}"
    else:
        raw = _rewards_body(limit, seed)
        path = "/v1/rewards"

        def body(t: int) -> bytes:
            return raw

    with ready.get_lock():
        ready.value += 1
    go.wait()
    t = 0
    while not stop.is_set():
        status, answer = conn.post(path, body(t))
        if status != 200:
            raise RuntimeError(f"{kind}: {status} {answer[:300]!r}")
        t += 1
        with done.get_lock():
            done.value += 1


@dataclass(frozen=True)
class CaseResult:
    server: str
    kind: str
    probes: list[float]  # seconds
    heavy_rate: float  # heavy requests a second, all clients

    def pct(self, q: float) -> float:
        return float(np.percentile(self.probes, q)) * 1e3


def run_case(port: int, kind: str, probes: int, limit: int, server: str) -> CaseResult:
    ctx = multiprocessing.get_context("spawn")
    go, stop = ctx.Event(), ctx.Event()
    ready, done = ctx.Value("l", 0), ctx.Value("l", 0)
    procs = []
    if kind != "none":
        for k in range(HEAVY_CLIENTS):
            p = ctx.Process(target=_heavy, args=(kind, port, limit, k, go, stop, ready, done))
            p.start()
            procs.append(p)
    conn = _Conn(port)
    sid = conn.session()
    obs = _observations(1, 99)
    rng = random.Random(0)
    while ready.value < len(procs):  # every client's setup (sessions, bodies) first
        if not all(p.is_alive() for p in procs):
            raise RuntimeError(f"a {kind} client failed while setting up")
        time.sleep(0.05)
    go.set()
    time.sleep(1.0 if kind != "none" else 0.0)
    start_done, start = done.value, time.perf_counter()
    latencies = []
    for t in range(probes):
        req = b'{"t":%d,"observations":%s}' % (t, obs)
        t0 = time.perf_counter()
        status, answer = conn.post(f"/v1/sessions/{sid}/steps", req)
        latencies.append(time.perf_counter() - t0)
        if status != 200:
            raise RuntimeError(f"probe: {status} {answer[:300]!r}")
        time.sleep(rng.uniform(0.001, 0.01))
    seconds = time.perf_counter() - start
    rate = (done.value - start_done) / seconds
    stop.set()
    for p in procs:
        p.join(60)
        if p.exitcode not in (0, None):
            raise RuntimeError(f"a {kind} client failed (exit code {p.exitcode})")
    return CaseResult(server, kind, latencies, rate)


# -- servers ----------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Server:
    def __init__(self, how: str, tmp: Path, src: Path | None = None) -> None:
        self.port = _free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        env.update(
            SPECTATOR_MODELS_DIR=str(MODELS),
            SPECTATOR_POLL_INTERVAL_S="0",
            SPECTATOR_LABEL_STORE=f"sqlite:///{tmp / 'labels.sqlite'}",
            SPECTATOR_LOG_LEVEL="warning",
        )
        if src is not None:
            env["PYTHONPATH"] = str(src / "build" / "namespace")
        if how == "uvicorn":
            cmd = [
                sys.executable, "-m", "uvicorn", "--factory",
                "spectator.service.api.app:create_app", "--port", str(self.port),
                "--log-level", "warning", "--no-access-log",
            ]  # fmt: skip
        else:
            cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(self.port)]
        self.log = tmp / f"server-{self.port}.log"
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(
                cmd, cwd=tmp, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setaffinity(self.proc.pid, {0})
        self._wait_ready()

    def _wait_ready(self, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited:\n{self.log.read_text()[-3000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=1) as s:
                    s.sendall(b"GET /readyz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
                    if s.recv(64).startswith(b"HTTP/1.1 200"):
                        return
            except OSError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server not ready:\n{self.log.read_text()[-3000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)


def _run_server(label: str, how: str, tmp: Path, src: Path | None, probes: int) -> list[CaseResult]:
    from spectator.service.settings import Settings

    limit = Settings().max_body_bytes
    server = _Server(how, tmp, src)
    try:
        out = []
        for kind in KINDS:
            result = run_case(server.port, kind, probes, limit, label)
            print(
                f"{label:32} {kind:14} p50 {result.pct(50):7.2f} ms  p99 {result.pct(99):7.2f} "
                f"ms  max {max(result.probes) * 1e3:7.2f} ms  heavy {result.heavy_rate:6.1f} req/s",
                flush=True,
            )
            out.append(result)
        return out
    finally:
        server.stop()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--before", type=Path, help="a source tree to run first (the code before)")
    parser.add_argument("--probes", type=int, default=400)
    parser.add_argument("--quick", action="store_true", help="100 probes, write nothing")
    args = parser.parse_args(argv)
    probes = 100 if args.quick else args.probes
    load = os.getloadavg()
    results: list[CaseResult] = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.before is not None:
            rev = subprocess.run(
                ["git", "-C", str(args.before), "rev-parse", "--short", "HEAD"],
                capture_output=True, text=True, check=False,
            ).stdout.strip()  # fmt: skip
            results += _run_server(f"before ({rev})", "serve", Path(tmp), args.before, probes)
        results += _run_server("after: spectator serve", "serve", Path(tmp), None, probes)
        results += _run_server("after, plain uvicorn", "uvicorn", Path(tmp), None, probes)
    if args.quick:
        return
    rows = [
        [
            r.server,
            r.kind if r.kind != "none" else "none (baseline)",
            f"{r.pct(50):.2f}",
            f"{r.pct(99):.2f}",
            f"{max(r.probes) * 1e3:.2f}",
            f"{r.heavy_rate:.1f}" if r.kind != "none" else "",
        ]
        for r in results
    ]
    command = "python -m benchmarks.loop_latency" + (" --before DIR" if args.before else "")
    body = (
        f"`{command}`: {probes} one-step probes per row, {HEAVY_CLIENTS} heavy clients "
        f"sending the largest request of their kind in a loop (`{MODEL}`; session steps of "
        "1,024 observations, vector steps of 1,024 items, `/v1/rewards` bodies of 1 MiB), one "
        "server worker pinned to one core, the clients on the other. "
        + machine_line(load)
        + "\n\n"
        + markdown_table(
            ["server", "heavy clients", "probe p50 ms", "p99 ms", "max ms", "heavy req/s"], rows
        )
    )
    write_section("loop_latency", body, RELIABILITY_MD)
    print(f"wrote {RELIABILITY_MD}")


if __name__ == "__main__":
    main()
