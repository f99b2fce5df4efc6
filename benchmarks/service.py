"""The reward service under load, against a bare FastAPI endpoint (each section's report states
its target) and with micro-batching on and off; the Redis store against the memory store, and
two servers sharing one Redis.

Run: ``python -m benchmarks.service`` (about two and a half minutes; ``--quick`` for a smoke run
that prints and writes nothing). Needs Redis for section 5 (``SPECTATOR_REDIS_URL``, default
redis://127.0.0.1:6379/0; skipped if none answers). Writes the ``service`` section of
docs/benchmarks.md.

Every server is a real uvicorn process (one worker, uvloop + httptools) on 127.0.0.1, pinned
to CPU 0 while the client processes run on CPU 1, so on a 2-core machine client and
server do not take turns on one core. The model is a nav2d-size CSC (2→64→32→32, LSTM 2,
head 34→16→1), the size the 2D tasks serve. Baselines run in the same invocation.

Several workers sharing Redis: ``spectator serve --workers 2`` on the Redis store (both
workers on CPU 0 with everything else; on this 2-core machine the figure is what sharing
costs, not what more cores would give), and two single-worker servers on one Redis with
each session's steps alternating between them, every step reaching the server that did not
take the one before (the worst case for the record copies each worker keeps: every step
reads the record and writes it, two round trips).
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from benchmarks.report import write_section
from benchmarks.service_load import LoadResult, RequestSpec, load, read_response, sequential
from benchmarks.service_profile import asgi_profile, session_memory
from benchmarks.service_report import ms, report

ROOT = Path(__file__).resolve().parents[1]
WORKERS2 = "step, Redis store, 2 workers"
SECOND = "second server on the same Redis"
STEP_BODY = '{"t":{t},"observations":[[0.31,0.62]]}'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    def __init__(self, kind: str, models: Path, **env: str) -> None:
        self.port = _free_port()
        self.kind = kind
        full = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        full.update({f"SPECTATOR_{k.upper()}": v for k, v in env.items()})
        full["SPECTATOR_MODELS_DIR"] = str(models)
        full["SPECTATOR_POLL_INTERVAL_S"] = "0"
        full["SPECTATOR_LOG_LEVEL"] = "warning"
        if kind == "bare":
            cmd = [sys.executable, "-m", "uvicorn", "benchmarks.service_bare:app"]
            cmd += ["--port", str(self.port), "--no-access-log", "--log-level", "warning"]
        else:
            cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(self.port)]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=full, start_new_session=True)
        if hasattr(os, "sched_setaffinity") and (os.cpu_count() or 1) >= 2:
            os.sched_setaffinity(self.proc.pid, {0})
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        path = "/healthz" if kind == "bare" else "/readyz"
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + path, timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                time.sleep(0.1)
        raise RuntimeError(f"{kind} server did not start")

    def sessions(self, n: int, model: str = "key-csc") -> list[str]:
        if self.kind == "bare":
            return [f"s{i}" for i in range(n)]
        with httpx.Client(base_url=self.url) as client:
            return [
                client.post("/v1/sessions", json={"model": model}).json()["session_id"]
                for _ in range(n)
            ]

    def spec(self, vector: bool = False) -> RequestSpec:
        if vector:
            return RequestSpec("/v1/steps", "{sid}", self.port)
        path = "/bare/{sid}" if self.kind == "bare" else "/v1/sessions/{sid}/steps"
        return RequestSpec(path, STEP_BODY, self.port)

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGTERM)  # the group our child leads
        self.proc.wait(20)


def _models_dir() -> Path:
    import torch

    from spectator.models import ModelConfig, build_model, save_checkpoint

    root = Path(tempfile.mkdtemp(prefix="spectator-bench-"))
    torch.manual_seed(0)
    model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
    save_checkpoint(model.eval(), root / "key-csc" / "v1.safetensors", task="key")
    return root


def _httpx_sequential(server: Server, n: int) -> list[float]:
    sid = server.sessions(1)[0]
    spec = server.spec()
    out: list[float] = []
    with httpx.Client(base_url=server.url) as client:
        for t in range(200 + n):
            body = STEP_BODY.replace("{t}", str(t))
            t0 = time.perf_counter()
            client.post(
                spec.path.replace("{sid}", sid),
                content=body,
                headers={"content-type": "application/json"},
            )
            if t >= 200:
                out.append(time.perf_counter() - t0)
    return out


def _alternating(a: Server, b: Server, n: int, warmup: int = 200) -> LoadResult:
    """One session's one-step requests, each to the other server than the one before."""
    import asyncio

    sid = a.sessions(1)[0]
    specs = (a.spec(), b.spec())

    async def run() -> LoadResult:
        conns = [await asyncio.open_connection(s.host, s.port) for s in specs]
        latencies: list[float] = []
        errors = 0
        t_start = time.perf_counter()
        for t in range(warmup + n):
            if t == warmup:
                t_start = time.perf_counter()
            reader, writer = conns[t % 2]
            t0 = time.perf_counter()
            writer.write(specs[t % 2].request(sid, t))
            status, _ = await read_response(reader)
            if t >= warmup:
                latencies.append(time.perf_counter() - t0)
                errors += status != 200
        for _, writer in conns:
            writer.close()
        return LoadResult(n, time.perf_counter() - t_start, latencies, errors)

    return asyncio.run(run())


def _vector_body(sids: list[str]) -> str:
    items = ",".join(f'{{"session_id":"{s}","t":{{t}},"observation":[0.31,0.62]}}' for s in sids)
    return '{"items":[' + items + "]}"


def _vector_load(
    server: Server,
    conns: int,
    envs: int,
    processes: int,
    duration: float,
    model: str = "key-csc",
) -> LoadResult:
    """``conns`` connections, each stepping its own ``envs`` sessions (of ``model``) per
    request."""
    groups = [server.sessions(envs, model) for _ in range(conns)]
    bodies = [_vector_body(g) for g in groups]
    # RequestSpec fills {sid} with the whole body: one "session id" per connection.
    return load(server.spec(vector=True), bodies, processes=processes, duration=duration, cpu=1)


def _merge(into: dict[str, LoadResult], name: str, result: LoadResult) -> None:
    old = into.get(name)
    if old is None:
        into[name] = result
        return
    into[name] = LoadResult(
        old.requests + result.requests,
        old.seconds + result.seconds,
        old.latencies + result.latencies,
        old.errors + result.errors,
    )


def _redis_url() -> str | None:
    import redis

    url = os.environ.get("SPECTATOR_REDIS_URL", "redis://127.0.0.1:6379/0")
    try:
        redis.Redis.from_url(url, socket_connect_timeout=1).ping()
    except (redis.RedisError, OSError):
        return None
    return url


def _clean_redis(url: str, prefix: str) -> None:
    import redis

    client = redis.Redis.from_url(url)
    keys = list(client.scan_iter(match=f"{prefix}*", count=1000))
    if keys:
        client.delete(*keys)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs, printed only (a smoke test)"
    )
    args = parser.parse_args()
    n_seq, duration, procs = (300, 1.0, 3) if args.quick else (500, 2.0, 4)
    load_before = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    models = _models_dir()
    redis_url = _redis_url()
    prefix = f"spectator-bench:{secrets.token_hex(4)}:"
    configs: dict[str, dict[str, str]] = {
        "bare FastAPI endpoint": {},
        "step, memory store": {},
        "step, memory store, micro-batching": {"microbatch": "true"},
    }
    redis_env = {"session_store": redis_url or "", "redis_prefix": prefix}
    if redis_url:
        configs["step, Redis store"] = redis_env
        configs[WORKERS2] = redis_env | {"workers": "2"}
    rounds = 1 if args.quick else 3
    seq_rounds = 2 if args.quick else 7
    rounds_p50: dict[str, list[float]] = {}
    rounds_rate: dict[str, list[float]] = {}
    seq: dict[str, LoadResult] = {}
    seq_httpx: dict[str, list[float]] = {}
    conc: dict[str, LoadResult] = {}
    vector: dict[str, LoadResult] = {}
    servers: dict[str, Server] = {}
    alternating: LoadResult | None = None
    try:
        for name, env in configs.items():
            servers[name] = Server(
                "bare" if name.startswith("bare") else "spectator", models, **env
            )
        if redis_url:
            servers[SECOND] = Server("spectator", models, **redis_env)
        # Rounds interleave the servers, so a change in the machine's other load during the
        # run falls on every configuration alike; sequential rounds are short and many, so
        # that each round gives a paired on/off comparison.
        sequential_servers = {n: s for n, s in servers.items() if n not in (WORKERS2, SECOND)}
        seq_sids = {name: server.sessions(1)[0] for name, server in sequential_servers.items()}
        seq_t = dict.fromkeys(sequential_servers, 0)
        for r in range(seq_rounds):
            print(f"sequential round {r + 1}/{seq_rounds}", flush=True)
            for name, server in sequential_servers.items():
                result = sequential(server.spec(), seq_sids[name], n=n_seq, start=seq_t[name])
                seq_t[name] += n_seq + 200
                _merge(seq, name, result)
                rounds_p50.setdefault(name, []).append(ms(result.latencies, 50))
            if redis_url:
                result = _alternating(servers["step, Redis store"], servers[SECOND], n_seq)
                if alternating is None:
                    alternating = result
                else:
                    alternating.latencies.extend(result.latencies)
                    alternating.errors += result.errors
        for name, server in sequential_servers.items():
            seq_httpx[name] = _httpx_sequential(server, n_seq)
        for r in range(rounds):
            for name, server in servers.items():
                if name == SECOND:
                    continue
                print(f"load round {r + 1}/{rounds}: {name}", flush=True)
                sids = server.sessions(64)
                result = load(server.spec(), sids, processes=procs, duration=duration, cpu=1)
                _merge(conc, name, result)
                rounds_rate.setdefault(name, []).append(result.rate)
                if not name.startswith("bare") and "micro" not in name:
                    _merge(vector, name, _vector_load(server, 8, 64, procs, duration))
    finally:
        for server in servers.values():
            server.stop()
        if redis_url:
            _clean_redis(redis_url, prefix)
    print("in-process profile and memory", flush=True)
    profile = asgi_profile(models, n=500 if args.quick else 3000)
    memory = session_memory(models, n=2000 if args.quick else 20_000)
    mb, mem = "step, memory store, micro-batching", "step, memory store"
    ratios = [a / b for a, b in zip(rounds_p50[mb], rounds_p50[mem], strict=True)]
    gains = [a / b for a, b in zip(rounds_rate[mb], rounds_rate[mem], strict=True)]
    body = report(
        seq,
        seq_httpx,
        conc,
        vector,
        profile,
        memory,
        procs,
        f"{rounds} × {duration:g}",
        load_before,
        ratios,
        gains,
        alternating,
    )
    if args.quick:
        print("(--quick: docs/benchmarks.md left as it was)")
    else:
        write_section("service", body)
    print(body)


if __name__ == "__main__":
    main()
