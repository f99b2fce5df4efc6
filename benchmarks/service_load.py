"""Load generation for the service benchmarks: a minimal HTTP/1.1 client, in several processes.

One shared ``httpx.AsyncClient`` tops out near 400 req/s (we measured it), far below what one
uvicorn worker serves, so it would measure the client. Here each connection is a raw
asyncio stream that writes a pre-formatted request and reads the response by its
Content-Length: a few tens of microseconds of client work per request. Load comes from
several processes (spawned, so they never inherit torch), each driving some keep-alive
connections, started together at one wall-clock instant.

Holds :func:`sequential` (one connection, N requests, latencies) and :func:`load` (many
connections over processes for a fixed time: throughput and latencies). Requests come from
a :class:`RequestSpec`: a path template and a body template filled per request with the
connection's session id and the step index.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

__all__ = ["LoadResult", "RequestSpec", "load", "read_response", "sequential"]


@dataclass(frozen=True)
class RequestSpec:
    """``POST path`` with ``body``; ``{sid}`` and ``{t}`` are filled per request. ``ok``: the
    end of a body that counts as answered (a vector step's answers 200 with its items'
    errors inside: ``"errors":0}``); None: any 200."""

    path: str
    body: str
    port: int
    host: str = "127.0.0.1"
    ok: bytes | None = None

    def request(self, sid: str, t: int) -> bytes:
        """The request's bytes: a connection's pieces are encoded once and joined around
        each ``t``, so that a 64-environment body costs the client one join, not a format."""
        pieces = _PIECES.get((self, sid))
        if pieces is None:
            head = (
                f"POST {self.path.replace('{sid}', sid)} HTTP/1.1\r\nHost: {self.host}\r\n"
                "Content-Type: application/json\r\nContent-Length: "
            )
            parts = [p.encode() for p in self.body.replace("{sid}", sid).split("{t}")]
            pieces = _PIECES[self, sid] = (head.encode(), parts)
        body = str(t).encode().join(pieces[1])
        return b"%b%d\r\n\r\n%b" % (pieces[0], len(body), body)


_PIECES: dict[tuple[RequestSpec, str], tuple[bytes, list[bytes]]] = {}


@dataclass
class LoadResult:
    """``requests`` answered in the ``seconds`` measured (their latencies, how many were not
    200); ``sent``: every request of the run, the warm-up's included, and ``client_cpu_s``
    the client processes' CPU seconds for all of them; ``server_cpu_s``: the server's CPU
    seconds over the whole run, when the caller measured it (:meth:`server_ms`)."""

    requests: int
    seconds: float
    latencies: list[float]
    errors: int
    sent: int = 0
    client_cpu_s: float = 0.0
    server_cpu_s: float | None = None

    @property
    def rate(self) -> float:
        return self.requests / self.seconds

    def client_ms(self) -> float:
        """Client CPU milliseconds per request (all the client processes' together)."""
        return self.client_cpu_s / max(self.sent, 1) * 1e3

    def server_ms(self) -> float | None:
        """Server CPU milliseconds per request, or None when it was not measured."""
        if self.server_cpu_s is None:
            return None
        return self.server_cpu_s / max(self.sent, 1) * 1e3


async def read_response(reader: asyncio.StreamReader) -> tuple[int, bytes]:
    """One HTTP/1.1 response off a keep-alive connection: (status, body)."""
    head = await reader.readuntil(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n"):
        if line[:15].lower() == b"content-length:":
            length = int(line[15:])
            break
    return int(head[9:12]), await reader.readexactly(length)


async def _exchange(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, request: bytes, ok: bytes | None
) -> bool:
    writer.write(request)
    status, body = await read_response(reader)
    return status == 200 and (ok is None or body.endswith(ok))


async def _connection(
    spec: RequestSpec, sid: str, start: float, stop: float, warm: float, out: list[float]
) -> tuple[int, int, int]:
    reader, writer = await asyncio.open_connection(spec.host, spec.port)
    t = 0
    done = errors = 0
    try:
        while time.time() < start - warm:
            await asyncio.sleep(0.005)
        while True:
            now = time.time()
            if now >= stop:
                break
            t0 = time.perf_counter()
            ok = await _exchange(reader, writer, spec.request(sid, t), spec.ok)
            if now >= start:
                out.append(time.perf_counter() - t0)
                done += 1
                errors += not ok
            t += 1
    finally:
        writer.close()
    return done, errors, t


def _client_process(
    spec: RequestSpec, sids: list[str], start: float, duration: float, cpu: int | None
) -> tuple[int, int, list[float], int, float]:
    """(answered in the window, errors, their latencies, requests sent in all, CPU seconds)."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        pass
    latencies: list[float] = []

    async def run() -> list[tuple[int, int, int]]:
        return await asyncio.gather(
            *(_connection(spec, s, start, start + duration, 0.5, latencies) for s in sids)
        )

    cpu0 = time.process_time()
    results = asyncio.run(run())
    cpu_s = time.process_time() - cpu0
    done, errors, sent = (sum(r[k] for r in results) for k in range(3))
    return done, errors, latencies, sent, cpu_s


def load(
    spec: RequestSpec,
    sids: list[str],
    *,
    processes: int,
    duration: float,
    cpu: int | None = None,
) -> LoadResult:
    """``len(sids)`` connections (one session each) over ``processes`` for ``duration`` s."""
    groups = [sids[i::processes] for i in range(processes)]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(processes, mp_context=ctx) as pool:
        # Every process started and its imports done before the clock starts: on a loaded
        # machine a spawned process took longer than a fixed lead (the run measured nothing).
        for ready in [pool.submit(time.sleep, 0.05) for _ in range(2 * processes)]:
            ready.result()
        start = time.time() + 0.5 + 0.1 * processes
        futures = [pool.submit(_client_process, spec, g, start, duration, cpu) for g in groups]
        parts = [f.result() for f in futures]
    latencies = [x for p in parts for x in p[2]]
    return LoadResult(
        sum(p[0] for p in parts),
        duration,
        latencies,
        sum(p[1] for p in parts),
        sent=sum(p[3] for p in parts),
        client_cpu_s=sum(p[4] for p in parts),
    )


def sequential(
    spec: RequestSpec, sid: str, *, n: int, warmup: int = 200, start: int = 0
) -> LoadResult:
    """One keep-alive connection, one request at a time: ``n`` timed after ``warmup``;
    step indices run from ``start``."""

    async def run() -> LoadResult:
        reader, writer = await asyncio.open_connection(spec.host, spec.port)
        latencies: list[float] = []
        errors = 0
        t_start = time.perf_counter()
        for t in range(warmup + n):
            if t == warmup:
                t_start = time.perf_counter()
            t0 = time.perf_counter()
            ok = await _exchange(reader, writer, spec.request(sid, start + t), spec.ok)
            if t >= warmup:
                latencies.append(time.perf_counter() - t0)
                errors += not ok
        writer.close()
        return LoadResult(n, time.perf_counter() - t_start, latencies, errors)

    return asyncio.run(run())
