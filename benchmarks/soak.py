"""Soak: many episodes stepping concurrently for minutes, against a real ``spectator serve``.

Run: ``python -m benchmarks.soak`` (1,000 concurrent episodes for 5 minutes, then the
session TTL to let abandoned sessions expire: about 6 minutes in all); ``--quick`` for a
20-second smoke run that writes nothing. Talks to 127.0.0.1 only; bounded by ``--duration``
and by the per-request timeout.

Each of ``--sessions`` slots plays episodes one after another: create a session, step it
``--steps`` times (one observation a request, a think time of ``--think`` seconds between
steps, as an agent acting in an environment would), then close it, except a fraction
``--abandon`` of episodes whose client vanishes mid-episode without closing (they must
expire after ``--ttl``). Every 5 s the server's resident memory (``VmRSS`` of the worker,
from ``/proc``) and its open sessions (``spectator_sessions_active``) are sampled. When
the time is up, open episodes are closed as a client would, and sampling goes on for the
TTL plus a sweep, so the end shows whether memory comes back once sessions close and
expire.

Writes the ``soak`` section of docs/guide/reliability.md and docs/guide/reliability-soak.png.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import secrets
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from benchmarks.report import machine_line, markdown_table, write_section
from benchmarks.service import Server, _models_dir
from benchmarks.service_load import read_response

__all__ = ["SoakConfig", "SoakResult", "run"]

ROOT = Path(__file__).resolve().parents[1]
RELIABILITY_MD = ROOT / "docs" / "guide" / "reliability.md"
FIGURE = ROOT / "docs" / "guide" / "reliability-soak.png"
_SAMPLE_S = 5.0


@dataclass(frozen=True)
class SoakConfig:
    sessions: int = 1000
    duration: float = 300.0
    ttl: float = 30.0
    steps: tuple[int, int] = (20, 100)
    think: tuple[float, float] = (1.0, 4.0)
    abandon: float = 0.1
    timeout: float = 30.0
    seed: int = 0
    store: str = "memory"


@dataclass
class SoakResult:
    config: SoakConfig
    latencies: dict[str, list[float]] = field(default_factory=dict)  # kind → seconds
    statuses: dict[int, int] = field(default_factory=dict)  # status (0: no answer) → count
    failures: list[str] = field(default_factory=list)  # the first few unexpected answers
    episodes: dict[str, int] = field(default_factory=dict)  # started, closed, abandoned
    samples: list[tuple[float, float, int]] = field(default_factory=list)  # s, MiB, sessions
    load_end_s: float = 0.0

    def record(self, kind: str, status: int, seconds: float, body: bytes) -> None:
        self.latencies.setdefault(kind, []).append(seconds)
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if status not in (200, 201) and len(self.failures) < 10:
            self.failures.append(f"{kind} {status}: {body[:200]!r}")

    @property
    def errors(self) -> int:
        return sum(n for status, n in self.statuses.items() if status not in (200, 201))


class _Connection:
    """One keep-alive HTTP/1.1 connection (a few µs of client work a request)."""

    def __init__(self, port: int, timeout: float) -> None:
        self.port = port
        self.timeout = timeout
        self.streams: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def request(self, method: str, path: str, body: object = None) -> tuple[int, bytes]:
        payload = json.dumps(body).encode() if body is not None else b""
        head = (
            f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Content-Type: application/json\r\nContent-Length: {len(payload)}\r\n\r\n"
        )
        try:
            return await asyncio.wait_for(self._exchange(head.encode() + payload), self.timeout)
        except (TimeoutError, OSError, asyncio.IncompleteReadError, ValueError):
            self.close()
            return 0, b"no answer"

    async def _exchange(self, request: bytes) -> tuple[int, bytes]:
        if self.streams is None:
            self.streams = await asyncio.open_connection("127.0.0.1", self.port)
        reader, writer = self.streams
        writer.write(request)
        return await read_response(reader)

    def close(self) -> None:
        if self.streams is not None:
            self.streams[1].close()
            self.streams = None


async def _slot(cfg: SoakConfig, port: int, stop: float, rng: random.Random, out: SoakResult):
    conn = _Connection(port, cfg.timeout)
    await asyncio.sleep(rng.uniform(0, cfg.think[1]))  # spread the starts
    try:
        while time.monotonic() < stop:
            t0 = time.perf_counter()
            status, body = await conn.request("POST", "/v1/sessions", {"model": "key-csc"})
            out.record("create", status, time.perf_counter() - t0, body)
            if status != 201:
                await asyncio.sleep(1.0)
                continue
            sid = json.loads(body)["session_id"]
            out.episodes["started"] = out.episodes.get("started", 0) + 1
            steps = rng.randint(*cfg.steps)
            vanish_at = rng.randint(1, steps) if rng.random() < cfg.abandon else None
            t = 0
            while t < steps and time.monotonic() < stop:
                if t == vanish_at:
                    break
                await asyncio.sleep(rng.uniform(*cfg.think))
                obs = [[rng.uniform(-1, 2), rng.uniform(-1, 2)]]
                t0 = time.perf_counter()
                status, body = await conn.request(
                    "POST", f"/v1/sessions/{sid}/steps", {"t": t, "observations": obs}
                )
                out.record("step", status, time.perf_counter() - t0, body)
                if status == 200:
                    t += 1
                elif status != 0:
                    break  # an error the episode cannot go on from: counted, start anew
            if t == vanish_at:
                out.episodes["abandoned"] = out.episodes.get("abandoned", 0) + 1
                conn.close()  # the client vanishes: no DELETE, its connection dropped
                continue
            t0 = time.perf_counter()
            status, body = await conn.request("DELETE", f"/v1/sessions/{sid}")
            out.record("close", status, time.perf_counter() - t0, body)
            out.episodes["closed"] = out.episodes.get("closed", 0) + 1
    finally:
        conn.close()


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _active(client: httpx.Client) -> int:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("spectator_sessions_active "):
            return int(float(line.split()[1]))
    return -1


async def _sampler(server: Server, pid: int, t_start: float, until: float, out: SoakResult):
    with httpx.Client(base_url=server.url, timeout=30) as client:
        while time.monotonic() < until:
            active = await asyncio.to_thread(_active, client)
            out.samples.append((time.monotonic() - t_start, _rss_mib(pid), active))
            await asyncio.sleep(_SAMPLE_S)


async def _soak(cfg: SoakConfig, server: Server, pid: int) -> SoakResult:
    out = SoakResult(cfg)
    rng = random.Random(cfg.seed)
    t_start = time.monotonic()
    stop = t_start + cfg.duration
    # Abandoned sessions expire within the TTL and one sweep (TTL / 10) after the load.
    until = stop + cfg.ttl + max(cfg.ttl / 10, 1.0) + 2 * _SAMPLE_S
    sampler = asyncio.create_task(_sampler(server, pid, t_start, until, out))
    slots = [
        _slot(cfg, server.port, stop, random.Random(rng.random()), out) for _ in range(cfg.sessions)
    ]
    await asyncio.gather(*slots)
    out.load_end_s = time.monotonic() - t_start
    await sampler
    return out


def run(cfg: SoakConfig) -> SoakResult:
    """Starts a server (memory store, TTL ``cfg.ttl``), soaks it, stops it."""
    server = Server(
        "spectator",
        _models_dir(),
        session_ttl_s=str(cfg.ttl),
        max_sessions=str(max(10 * cfg.sessions, 1000)),
        session_store=cfg.store,
        redis_prefix=f"spectator-soak:{secrets.token_hex(6)}:",
    )
    try:
        pid = int(httpx.get(server.url + "/healthz").json()["pid"])  # the worker's
        return asyncio.run(_soak(cfg, server, pid))
    finally:
        server.stop()


# -- report -------------------------------------------------------------------------------
def _ms(values: list[float], q: float) -> str:
    return f"{np.quantile(values, q) * 1000:.1f}" if values else "-"


def summary(res: SoakResult) -> dict[str, float]:
    """The figures docs/guide/reliability.md quotes."""
    s = np.array(res.samples, dtype=float)
    loaded = s[(s[:, 0] >= 60) & (s[:, 0] <= res.load_end_s)]
    slope = float(np.polyfit(loaded[:, 0] / 60, loaded[:, 1], 1)[0]) if len(loaded) > 2 else 0.0
    steps = res.latencies.get("step", [])
    return {
        "requests": float(sum(res.statuses.values())),
        "errors": float(res.errors),
        "step_p50_ms": float(np.quantile(steps, 0.5) * 1000) if steps else float("nan"),
        "step_p99_ms": float(np.quantile(steps, 0.99) * 1000) if steps else float("nan"),
        "rss_start_mib": float(s[0, 1]),
        "rss_max_mib": float(s[:, 1].max()),
        "rss_at_60s_mib": float(loaded[0, 1]) if len(loaded) else float("nan"),
        "rss_load_end_mib": float(s[s[:, 0] <= res.load_end_s][-1, 1]),
        "rss_final_mib": float(s[-1, 1]),
        "rss_slope_mib_per_min": slope,
        "sessions_max": float(s[:, 2].max()),
        "sessions_final": float(s[-1, 2]),
    }


def _figure(res: SoakResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.array(res.samples, dtype=float)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax1.plot(s[:, 0], s[:, 1], color="tab:blue")
    ax1.set_ylabel("server RSS (MiB)")
    ax1.set_ylim(0, s[:, 1].max() * 1.15)
    ax1b = ax1.twinx()
    ax1b.plot(s[:, 0], s[:, 2], color="tab:orange")
    ax1b.set_ylabel("open sessions", color="tab:orange")
    for ax in (ax1, ax2):
        ax.axvline(res.load_end_s, color="grey", ls="--", lw=1)
    ax1.set_title(
        f"{res.config.sessions} concurrent episodes for {res.config.duration:g} s, "
        f"then TTL {res.config.ttl:g} s (dashed: load ends)"
    )
    steps = res.latencies.get("step", [])
    if steps:
        # Step latencies in 10 s windows, by the order they were recorded.
        per = max(1, len(steps) // max(1, int(res.load_end_s / 10)))
        windows = [steps[i : i + per] for i in range(0, len(steps), per)]
        x = np.linspace(0, res.load_end_s, len(windows))
        ax2.plot(x, [np.quantile(w, 0.5) * 1000 for w in windows], label="p50")
        ax2.plot(x, [np.quantile(w, 0.99) * 1000 for w in windows], label="p99")
        ax2.set_yscale("log")
        ax2.legend()
    ax2.set_ylabel("step latency (ms)")
    ax2.set_xlabel("seconds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(res: SoakResult, command: str) -> str:
    cfg = res.config
    fig = summary(res)
    statuses = ", ".join(f"{k or 'no answer'}: {v}" for k, v in sorted(res.statuses.items()))
    rows = [
        [kind, str(len(v)), _ms(v, 0.5), _ms(v, 0.99), f"{max(v) * 1000:.1f}"]
        for kind, v in sorted(res.latencies.items())
    ]
    text = (
        f"`{command}`: {cfg.sessions} concurrent episode slots for {cfg.duration:g} s against "
        f"one worker ({cfg.store.split('@')[-1]} store, TTL {cfg.ttl:g} s), "
        f"{cfg.steps[0]}–{cfg.steps[1]} steps an episode, "
        f"{cfg.think[0]:g}–{cfg.think[1]:g} s between steps, "
        f"{cfg.abandon:.0%} of episodes abandoned mid-way without a DELETE.\n\n"
        f"{machine_line()}\n\n"
        f"Episodes: {res.episodes.get('started', 0)} started, {res.episodes.get('closed', 0)} "
        f"closed, {res.episodes.get('abandoned', 0)} abandoned. Requests: {fig['requests']:.0f}; "
        f"answers by status: {statuses}; errors: {fig['errors']:.0f}.\n\n"
        + markdown_table(["request", "count", "p50 ms", "p99 ms", "max ms"], rows)
        + "\nServer memory (RSS of the worker): "
        f"{fig['rss_start_mib']:.0f} MiB at start, {fig['rss_at_60s_mib']:.0f} MiB at 60 s, "
        f"{fig['rss_load_end_mib']:.0f} MiB when the load ended, {fig['rss_max_mib']:.0f} MiB "
        f"at most, {fig['rss_final_mib']:.0f} MiB after the TTL; slope from 60 s to the end "
        f"of the load {fig['rss_slope_mib_per_min']:+.2f} MiB/min. Open sessions: "
        f"{fig['sessions_max']:.0f} at most, {fig['sessions_final']:.0f} at the end.\n\n"
        "![soak](reliability-soak.png)\n"
    )
    if res.failures:
        text += "\nFirst unexpected answers:\n\n" + "".join(f"- `{f}`\n" for f in res.failures)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--ttl", type=float, default=30.0)
    parser.add_argument("--abandon", type=float, default=0.1)
    parser.add_argument("--store", default="memory", help="memory, or a Redis URL")
    parser.add_argument("--quick", action="store_true", help="20 sessions, 10 s; writes nothing")
    args = parser.parse_args()
    if args.quick:
        cfg = SoakConfig(
            sessions=20, duration=10, ttl=3, think=(0.05, 0.2), steps=(5, 20), store=args.store
        )
    else:
        cfg = SoakConfig(
            args.sessions, args.duration, args.ttl, abandon=args.abandon, store=args.store
        )
    res = run(cfg)
    command = " ".join(["python -m benchmarks.soak", *sys.argv[1:]])
    text = report(res, command)
    print(text)
    print(json.dumps(summary(res), indent=1))
    if not args.quick:
        _figure(res, FIGURE)
        write_section("soak", text, RELIABILITY_MD)


if __name__ == "__main__":
    main()
