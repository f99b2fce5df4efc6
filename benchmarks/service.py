"""The reward service under load, against a bare FastAPI endpoint (each section's report states
its target) and with micro-batching on and off; the Redis store against the memory store, and
two servers sharing one Redis.

Run: ``python -m benchmarks.service`` (about two and a half minutes; ``--quick`` for a smoke run
that prints and writes nothing). Needs Redis for section 5 (``SPECTATOR_REDIS_URL``, default
redis://127.0.0.1:6379/0; skipped if none answers). Writes the ``service`` section of
docs/benchmarks.md.

``--only SECTION [SECTION ...]`` runs some sections and prints their tables, writing nothing:
``sequential`` (1), ``sessions`` (2), ``vector`` (3), ``redis`` (the Redis servers, in whichever
of 1-3 run; alone, 1 and 2), ``microbatch`` (its server, in 1 and 2) and ``profile`` (the
in-process profile and section 4). ``--baseline REV`` also starts each single-worker step server
from revision REV of this repository (``git archive`` into a temporary folder, imported from
there), measured in the same interleaved rounds, and prints each figure against its baseline:
a before/after comparison on one machine state.

The target of section 3 is the server's capacity on one worker, so the measurement must show
the server, not the client: each connection's request is encoded once and only the step index
is joined in per request (:class:`~benchmarks.service_load.RequestSpec`), answers are read by
their Content-Length and checked by their last bytes (``"errors":0}``: a vector step answers 200
with its items' errors inside), and the vector table gives the server's CPU time per request
(its processes' utime + stime over the run, from /proc) and the client processes' beside the
rate. The env-steps per server CPU-second are what one worker could serve on a core of its
own; the rate is what it served on CPU 0 shared with the machine's other work.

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
import shutil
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
from benchmarks.service_profile import asgi_profile, session_memory, vector_stages
from benchmarks.service_report import guide_summary, ms, report

ROOT = Path(__file__).resolve().parents[1]
WORKERS2 = "step, Redis store, 2 workers"
SECOND = "second server on the same Redis"
STEP_BODY = '{"t":{t},"observations":[[0.31,0.62]]}'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: Runs ``spectator`` from another source tree (argv[1]): each package of the namespace from
#: that tree's folder, found before this checkout's editable install (pyproject.toml: the
#: top-level folders are spectator.models, spectator.service, ...).
_FROM_TREE = """
import importlib.util, os, sys
tree = sys.argv.pop(1)
folders = {"spectator": os.path.join(tree, "spectator")}
for name in os.listdir(tree):
    if name != "spectator" and os.path.isfile(os.path.join(tree, name, "__init__.py")):
        folders["spectator." + name] = os.path.join(tree, name)
class TreeFinder:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        folder = folders.get(fullname)
        if folder is None:
            return None
        init = os.path.join(folder, "__init__.py")
        return importlib.util.spec_from_file_location(
            fullname, init, submodule_search_locations=[folder]
        )
sys.meta_path.insert(0, TreeFinder)
sys.argv[0] = "spectator"
from spectator.cli import main
main()
"""


class Server:
    """A server process: ``kind`` "bare" or "spectator"; ``tree``: run spectator from that
    source tree (a baseline revision) instead of this checkout."""

    def __init__(self, kind: str, models: Path, tree: Path | None = None, **env: str) -> None:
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
        elif tree is not None:
            cmd = [sys.executable, "-c", _FROM_TREE, str(tree), "serve", "--port", str(self.port)]
        else:
            cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(self.port)]
        cwd = ROOT if tree is None else tree
        self.proc = subprocess.Popen(cmd, cwd=cwd, env=full, start_new_session=True)
        if hasattr(os, "sched_setaffinity") and (os.cpu_count() or 1) >= 2:
            os.sched_setaffinity(self.proc.pid, {0})
        self.url = f"http://127.0.0.1:{self.port}"
        # A loaded machine took over a minute to import torch and a baseline tree's modules
        # (compiled from source: nothing is cached there).
        deadline = time.monotonic() + 180
        path = "/healthz" if kind == "bare" else "/readyz"
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + path, timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        self.stop()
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
            return RequestSpec("/v1/steps", "{sid}", self.port, ok=b'"errors":0}')
        path = "/bare/{sid}" if self.kind == "bare" else "/v1/sessions/{sid}/steps"
        return RequestSpec(path, STEP_BODY, self.port)

    def cpu_seconds(self) -> float:
        """CPU seconds (user + system) the server's processes (its workers too: the process
        group it leads) have used so far."""
        total = 0
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rpartition(")")[2].split()
            except OSError:
                continue  # gone meanwhile
            if int(fields[2]) == self.proc.pid:  # the process group
                total += int(fields[11]) + int(fields[12])
        return total / os.sysconf("SC_CLK_TCK")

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
    cpu0 = server.cpu_seconds()
    result = load(server.spec(vector=True), bodies, processes=processes, duration=duration, cpu=1)
    result.server_cpu_s = server.cpu_seconds() - cpu0
    return result


def _merge(into: dict[str, LoadResult], name: str, result: LoadResult) -> None:
    old = into.get(name)
    if old is None:
        into[name] = result
        return
    server = None
    if old.server_cpu_s is not None and result.server_cpu_s is not None:
        server = old.server_cpu_s + result.server_cpu_s
    into[name] = LoadResult(
        old.requests + result.requests,
        old.seconds + result.seconds,
        old.latencies + result.latencies,
        old.errors + result.errors,
        old.sent + result.sent,
        old.client_cpu_s + result.client_cpu_s,
        server,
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


SECTIONS = ("sequential", "sessions", "vector", "redis", "microbatch", "profile")
BARE, MEM, MB, RED = (
    "bare FastAPI endpoint",
    "step, memory store",
    "step, memory store, micro-batching",
    "step, Redis store",
)


def _baseline_tree(rev: str) -> Path:
    """Revision ``rev`` of this repository, extracted into a temporary folder."""
    root = Path(tempfile.mkdtemp(prefix="spectator-baseline-"))
    archive = subprocess.run(
        ["git", "archive", rev], cwd=ROOT, capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    return root


def _configs(
    only: set[str], redis_url: str | None, prefix: str, baseline: str | None
) -> dict[str, tuple[dict[str, str], bool]]:
    """Each server to start: its settings, and whether it runs the baseline revision."""
    full = not only
    redis_env = {"session_store": redis_url or "", "redis_prefix": prefix}
    configs: dict[str, tuple[dict[str, str], bool]] = {}
    if full or only & {"sequential", "sessions", "vector", "redis", "microbatch"}:
        configs[BARE] = ({}, False)
    configs[MEM] = ({}, False)
    if full or "microbatch" in only:
        configs[MB] = ({"microbatch": "true"}, False)
    if redis_url and (full or "redis" in only):
        configs[RED] = (redis_env, False)
        configs[WORKERS2] = (redis_env | {"workers": "2"}, False)
    if baseline:
        # Single workers only: a worker process uvicorn spawns would import this checkout.
        for name, (env, _) in list(configs.items()):
            if name not in (BARE, WORKERS2):
                base_env = (
                    env | {"redis_prefix": f"{prefix}base:"} if "redis_prefix" in env else env
                )
                configs[f"{name} ({baseline})"] = (base_env, True)
    return configs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs, printed only (a smoke test)"
    )
    parser.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        default=[],
        help="run these sections and print them; docs/benchmarks.md is left as it was",
    )
    parser.add_argument(
        "--baseline",
        metavar="REV",
        help="also run each single-worker step server from git revision REV (printed only)",
    )
    args = parser.parse_args()
    only = set(args.only)
    printed_only = args.quick or bool(only) or bool(args.baseline)
    n_seq, duration, procs = (300, 1.0, 3) if args.quick else (500, 2.0, 4)
    load_before = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    models = _models_dir()
    redis_url = _redis_url()
    prefix = f"spectator-bench:{secrets.token_hex(4)}:"
    configs = _configs(only, redis_url, prefix, args.baseline)
    tree = _baseline_tree(args.baseline) if args.baseline else None
    full = not only
    run_seq = full or bool(only & {"sequential", "redis", "microbatch"})
    run_conc = full or bool(only & {"sessions", "redis", "microbatch"})
    run_vector = full or "vector" in only
    rounds = 1 if args.quick else 3
    seq_rounds = 2 if args.quick else 7
    rounds_p50: dict[str, list[float]] = {}
    rounds_rate: dict[str, list[float]] = {}
    rounds_vector: dict[str, list[float]] = {}
    seq: dict[str, LoadResult] = {}
    seq_httpx: dict[str, list[float]] = {}
    conc: dict[str, LoadResult] = {}
    vector: dict[str, LoadResult] = {}
    servers: dict[str, Server] = {}
    alternating: LoadResult | None = None
    try:
        for name, (env, from_baseline) in configs.items():
            kind = "bare" if name.startswith("bare") else "spectator"
            servers[name] = Server(kind, models, tree if from_baseline else None, **env)
        if RED in servers:
            servers[SECOND] = Server("spectator", models, **configs[RED][0])
        # Rounds interleave the servers, so a change in the machine's other load during the
        # run falls on every configuration alike; sequential rounds are short and many, so
        # that each round gives a paired on/off comparison.
        sequential_servers = {n: s for n, s in servers.items() if n not in (WORKERS2, SECOND)}
        seq_sids = {name: server.sessions(1)[0] for name, server in sequential_servers.items()}
        seq_t = dict.fromkeys(sequential_servers, 0)
        for r in range(seq_rounds if run_seq else 0):
            print(f"sequential round {r + 1}/{seq_rounds}", flush=True)
            for name, server in sequential_servers.items():
                result = sequential(server.spec(), seq_sids[name], n=n_seq, start=seq_t[name])
                seq_t[name] += n_seq + 200
                _merge(seq, name, result)
                rounds_p50.setdefault(name, []).append(ms(result.latencies, 50))
            if RED in servers:
                result = _alternating(servers[RED], servers[SECOND], n_seq)
                if alternating is None:
                    alternating = result
                else:
                    alternating.latencies.extend(result.latencies)
                    alternating.errors += result.errors
        for name, server in sequential_servers.items() if run_seq else ():
            seq_httpx[name] = _httpx_sequential(server, n_seq)
        for r in range(rounds if run_conc or run_vector else 0):
            for name, server in servers.items():
                if name == SECOND:
                    continue
                print(f"load round {r + 1}/{rounds}: {name}", flush=True)
                if run_conc:
                    sids = server.sessions(64)
                    result = load(server.spec(), sids, processes=procs, duration=duration, cpu=1)
                    _merge(conc, name, result)
                    rounds_rate.setdefault(name, []).append(result.rate)
                if run_vector and "micro" not in name:
                    result = _vector_load(server, 8, 64, procs, duration)
                    _merge(vector, name, result)
                    rounds_vector.setdefault(name, []).append(result.rate)
    finally:
        for server in servers.values():
            server.stop()
        if redis_url:
            _clean_redis(redis_url, prefix)
        if tree is not None:
            shutil.rmtree(tree, ignore_errors=True)
    if printed_only:
        print(
            _summary(seq, conc, vector, rounds_p50, rounds_rate, rounds_vector, args.baseline),
            flush=True,
        )
    if not (full or "profile" in only):
        print("(--only: docs/benchmarks.md left as it was)")
        return
    print("in-process profile and memory", flush=True)
    profile = asgi_profile(models, n=500 if args.quick else 3000)
    profile["stages"] = vector_stages(models, n=100 if args.quick else 600)
    memory = session_memory(models, n=2000 if args.quick else 20_000)
    if not full:
        print(f"in-process µs per request: {profile}\nmemory per session: {memory}")
        print("(--only: docs/benchmarks.md left as it was)")
        return
    ratios = [a / b for a, b in zip(rounds_p50[MB], rounds_p50[MEM], strict=True)]
    gains = [a / b for a, b in zip(rounds_rate[MB], rounds_rate[MEM], strict=True)]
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
    if printed_only:
        print("(--quick or --baseline: docs/benchmarks.md left as it was)")
    else:
        write_section("service", body)
        summary = guide_summary(seq, conc, vector, profile, body)
        write_section("service-targets", summary, ROOT / "docs" / "guide" / "service.md")
    print(body)


def _summary(
    seq: dict[str, LoadResult],
    conc: dict[str, LoadResult],
    vector: dict[str, LoadResult],
    rounds_p50: dict[str, list[float]],
    rounds_rate: dict[str, list[float]],
    rounds_vector: dict[str, list[float]],
    baseline: str | None,
) -> str:
    """The sections that ran, as plain tables; with a baseline, each server's figure over its
    baseline's, round by round (paired) and pooled."""

    def against(name: str, rounds: dict[str, list[float]]) -> str:
        base = f"{name} ({baseline})"
        if baseline is None or base not in rounds or name not in rounds:
            return ""
        paired = [a / b for a, b in zip(rounds[name], rounds[base], strict=True)]
        return f"  new/base per round {' '.join(f'{x:.2f}' for x in paired)}"

    lines = [f"load average now: {', '.join(f'{x:.1f}' for x in os.getloadavg())}"]
    if seq:
        bare = ms(seq[BARE].latencies, 50) if BARE in seq else None
        lines.append("\n1. sequential steps: p50 ms, p99 ms, p50 / bare")
        for name, r in seq.items():
            p50 = ms(r.latencies, 50)
            ratio = f"{p50 / bare:.2f}x" if bare else ""
            lines.append(
                f"  {name:52s} {p50:7.3f} {ms(r.latencies, 99):8.3f} {ratio:>6s} "
                f"errors {r.errors}{against(name, rounds_p50)}"
            )
        if RED in seq:
            red = ms(seq[RED].latencies, 50) / ms(seq[MEM].latencies, 50)
            lines.append(f"  Redis p50 / memory p50: {red:.2f}x")
    if conc:
        lines.append("\n2. 64 concurrent sessions: req/s, / bare, p50 ms")
        for name, r in conc.items():
            ratio = f"{r.rate / conc[BARE].rate:.2f}x" if BARE in conc else ""
            lines.append(
                f"  {name:52s} {r.rate:7,.0f} {ratio:>6s} {ms(r.latencies, 50):8.2f} "
                f"errors {r.errors}{against(name, rounds_rate)}"
            )
    if vector:
        lines.append(
            "\n3. POST /v1/steps x 64: req/s, env-steps/s, / bare, p50 ms, server CPU ms/request, "
            "env-steps per server CPU-second, client CPU ms/request"
        )
        for name, r in vector.items():
            server = r.server_ms()
            capacity = f"{64e3 / server:9,.0f}" if server else "        -"
            ratio = f"{r.rate / vector[BARE].rate:.2f}x" if BARE in vector else ""
            lines.append(
                f"  {name:52s} {r.rate:6,.0f} {r.rate * 64:8,.0f} {ratio:>6s} "
                f"{ms(r.latencies, 50):7.2f} {server or 0:6.3f} {capacity} {r.client_ms():6.3f} "
                f"errors {r.errors}{against(name, rounds_vector)}"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
