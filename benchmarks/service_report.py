"""The markdown of the service benchmark's section of docs/benchmarks.md, and the micro-batching
decision (:func:`report`), and the summary it writes into docs/guide/service.md
(:func:`guide_summary`); the measurements are in :mod:`benchmarks.service`."""

from __future__ import annotations

import os
from typing import cast

import numpy as np

from benchmarks.report import machine_line, markdown_table
from benchmarks.service_load import LoadResult

__all__ = ["guide_summary", "ms", "report"]


def ms(seconds: list[float], q: float) -> float:
    """The q-th percentile of ``seconds``, in milliseconds."""
    return float(np.percentile(np.asarray(seconds) * 1e3, q))


def report(
    seq: dict[str, LoadResult],
    seq_httpx: dict[str, list[float]],
    conc: dict[str, LoadResult],
    vector: dict[str, LoadResult],
    profile: dict[str, object],
    memory: dict[str, float],
    procs: int,
    duration: str,
    load_before: str,
    ratios: list[float],
    gains: list[float],
    alternating: LoadResult | None = None,
) -> str:
    bare = "bare FastAPI endpoint"
    p50_bare = ms(seq[bare].latencies, 50)
    targets = _targets(seq, conc, vector)
    rows = []
    for name, r in seq.items():
        rows.append(
            [
                name,
                f"{ms(r.latencies, 50):.3f}",
                f"{ms(r.latencies, 99):.3f}",
                f"{ms(r.latencies, 50) / p50_bare:.2f}×",
                f"{ms(seq_httpx[name], 50):.3f}",
                f"{r.errors}",
            ]
        )
    if alternating is not None:
        rows.append(
            [
                "step, Redis store, two servers, each step to the other one",
                f"{ms(alternating.latencies, 50):.3f}",
                f"{ms(alternating.latencies, 99):.3f}",
                f"{ms(alternating.latencies, 50) / p50_bare:.2f}×",
                "",
                f"{alternating.errors}",
            ]
        )
    seq_table = markdown_table(
        ["server", "p50 ms", "p99 ms", "p50 / bare", "p50 ms (httpx.Client)", "errors"], rows
    )
    rows = []
    for name, r in conc.items():
        rows.append(
            [
                name,
                f"{r.rate:,.0f}",
                f"{r.rate / conc[bare].rate:.2f}×",
                f"{ms(r.latencies, 50):.2f}",
                f"{ms(r.latencies, 99):.2f}",
                f"{r.errors}",
            ]
        )
    conc_table = markdown_table(["server", "req/s", "/ bare", "p50 ms", "p99 ms", "errors"], rows)
    rows = []
    for name, r in vector.items():
        server = r.server_ms()
        rows.append(
            [
                name,
                f"{r.rate:,.0f}",
                f"{r.rate * 64:,.0f}",
                f"{r.rate / vector[bare].rate:.2f}×" if bare in vector else "",
                f"{ms(r.latencies, 50):.2f}",
                f"{server:.3f}" if server else "",
                f"{64e3 / server:,.0f}" if server else "",
                f"{r.client_ms():.3f}",
                f"{r.errors}",
            ]
        )
    vec_table = markdown_table(
        [
            "server",
            "requests/s",
            "env-steps/s",
            "/ bare",
            "p50 ms",
            "server CPU ms / request",
            "env-steps per server CPU-second",
            "client CPU ms / request",
            "errors",
        ],
        rows,
    )
    prof = profile["profile"]
    assert isinstance(prof, list)
    prof_table = markdown_table(["layer", "share of step time"], [[k, f"{v:.0%}"] for k, v in prof])
    stages = profile.get("stages")
    stage_table = ""
    if isinstance(stages, list):
        whole = dict(stages)["total"]
        stage_table = (
            "\n`POST /v1/steps` with 64 environments, by stage (CPU time of the server's thread, "
            "timers around the functions that do each):\n\n"
            + markdown_table(
                ["stage", "µs per request", "share"],
                [[k, f"{v:.0f}", f"{v / whole:.0%}"] for k, v in stages],
            )
        )
    mb = "step, memory store, micro-batching"
    mem = "step, memory store"
    p50_on, p50_off = ms(seq[mb].latencies, 50), ms(seq[mem].latencies, 50)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    # Both effects are compared round by round (paired), which cancels the drift of the
    # machine's other load that pooled figures pick up; a median gain under 5% is within
    # run-to-run noise here. Beyond the acceptance rule (a gain, low-load p50 up ≤ 10%), a
    # tail that grows by half under load is not counted as a gain either.
    gain = float(np.median(gains)) - 1
    slower = float(np.median(ratios)) - 1
    tail = ms(conc[mb].latencies, 99) / ms(conc[mem].latencies, 99) - 1
    reasons = []
    if gain < 0.05:
        reasons.append(f"its median throughput gain is {gain:+.1%}, under 5%")
    if slower > 0.10:
        reasons.append(f"it raises low-load p50 by {slower:.1%}, over the 10% allowed")
    if tail > 0.5:
        reasons.append(f"it raises p99 under load by {tail:.0%}")
    decision = (
        "on by default: it gains throughput without raising low-load p50 by more than 10%"
        if not reasons
        else "off by default (SPECTATOR_MICROBATCH=false): " + "; ".join(reasons)
    )
    return f"""## Reward service (`python -m benchmarks.service`)

{targets}

{machine_line()} Load average before the run: {load_before}; after: {load}
(other work shares this machine). Servers: one uvicorn worker each, pinned to CPU 0;
clients on CPU 1, all started together and measured in interleaved rounds, so drift in
the machine's other load falls on every configuration alike. Model: nav2d-size CSC.
"Micro-batching" is `SPECTATOR_MICROBATCH=true` with the default window (one event-loop
turn). "2 workers" is `spectator serve --workers 2` on the Redis store, both workers on
CPU 0 (what sharing one Redis costs, not what more cores would give).

**1. Sequential single-session steps** ({len(seq[bare].latencies)} requests on one
keep-alive connection, raw asyncio client; the httpx column is what a Python agent using
`httpx.Client` sees). Target: p50 ≤ 1.2× the bare endpoint. The last row steps one session
through two single-worker servers on one Redis, each step to the other server: every step
then reads the record and writes it (two round trips, where a worker that took the step
before needs one).

{seq_table}
**2. 64 concurrent sessions** ({procs} client processes, 64 keep-alive connections, one
session each, {duration} s). Target: ≥ 0.7× the bare endpoint's throughput.

{conc_table}
**3. `POST /v1/steps` with 64 environments per request** (8 connections, {procs}
processes, {duration} s). Target: ≥ 60,000 env-steps/s on one worker. The server's CPU time
per request is its processes' user + system time over the run (from /proc) over every request
sent, warm-up included; the env-steps per server CPU-second are what one worker could serve
on a core of its own, the env-steps/s what it served on CPU 0 shared with the machine's other
work. The client's column is its processes' CPU time per request, on CPU 1 (an answer counts
only if it is a 200 whose items all stepped: `"errors":0`). The bare row is the floor: a
FastAPI endpoint that reads and parses the same body (orjson) and answers a constant of the
same size and shape (64 items of a session id, a reward, 2 hidden and 2 cell values, the next `t`).

{vec_table}
**4. Memory per session, in-memory store** (tracemalloc over {memory["n"]:,.0f} sessions
created through the service): {memory["idle"]:,.0f} bytes idle (fresh),
{memory["stepped"]:,.0f} bytes after one step (with the stored answer for retries).
Target: ≤ 2 KiB.

**5. Redis store against the in-memory store**: the "Redis store" rows above (same
requests; Redis on 127.0.0.1). Targets: p50 ≤ 1.5× the memory store's, throughput ≥ 0.6×
its.

**Where a step's server time goes** (in-process, the ASGI apps called directly, no
sockets): bare endpoint {profile["bare"]:.0f} µs, our step endpoint {profile["step"]:.0f} µs
per request ({profile["step"] / profile["bare"]:.2f}×); `POST /v1/steps` with 64 environments
{profile["vector"]:.0f} µs. cProfile of the step endpoint, by layer:

{prof_table}{stage_table}
**Micro-batching** (paired round by round): low-load p50 on/off
{", ".join(f"{r:.2f}" for r in ratios)}, median {slower:+.1%} (pooled: {p50_on:.3f} ms on,
{p50_off:.3f} ms off); 64-session throughput on/off {", ".join(f"{g:.2f}" for g in gains)},
median {gain:+.1%} (pooled: {conc[mb].rate:,.0f} against {conc[mem].rate:,.0f} req/s); p99
under that load {ms(conc[mb].latencies, 99):.1f} ms on against
{ms(conc[mem].latencies, 99):.1f} ms off ({tail:+.0%}).
Decision: {decision}.
"""


def _targets(
    seq: dict[str, LoadResult], conc: dict[str, LoadResult], vector: dict[str, LoadResult]
) -> str:
    """The issue's targets, each with its figure from this run and whether it was met."""
    bare, mem, red = "bare FastAPI endpoint", "step, memory store", "step, Redis store"

    def line(what: str, got: float, target: float, higher: bool, unit: str = "×") -> list[str]:
        met = got >= target if higher else got <= target
        sign = "≥" if higher else "≤"
        shown = f"{got:,.0f}" if unit == "" else f"{got:.2f}{unit}"
        goal = f"{target:,.0f}" if unit == "" else f"{target:g}{unit}"
        verdict = "met" if met else f"missed by {abs(got / target - 1):.0%}"
        return [what, f"{sign} {goal}", shown, verdict]

    p50 = {name: ms(r.latencies, 50) for name, r in seq.items()}
    rows = [
        line("sequential step p50 / bare", p50[mem] / p50[bare], 1.2, False),
        line("64 sessions' throughput / bare", conc[mem].rate / conc[bare].rate, 0.7, True),
        line("`POST /v1/steps` × 64, env-steps/s", vector[mem].rate * 64, 60_000, True, ""),
    ]
    server = vector[mem].server_ms()
    if server:
        rows.append(
            line("… per server CPU-second (one worker's capacity)", 64e3 / server, 60_000, True, "")
        )
    if red in seq:
        rows.append(line("Redis p50 / memory p50", p50[red] / p50[mem], 1.5, False))
        rows.append(line("Redis throughput / memory", conc[red].rate / conc[mem].rate, 0.6, True))
    return "**Targets** (this run):\n\n" + markdown_table(["target", "goal", "measured", ""], rows)


def guide_summary(
    seq: dict[str, LoadResult],
    conc: dict[str, LoadResult],
    vector: dict[str, LoadResult],
    profile: dict[str, object],
    body: str,
) -> str:
    """The ``service-targets`` section of docs/guide/service.md: this run's targets table,
    the vector step against its bare floor, where a step's time goes, and the micro-batching
    decision (``body``'s, the benchmarks page section this run wrote)."""
    bare, mem = "bare FastAPI endpoint", "step, memory store"
    decision = body.rpartition("Decision: ")[2].strip().rstrip(".")
    lines = [
        _targets(seq, conc, vector),
        "",
        f"{machine_line()} The full tables are in [benchmarks](../benchmarks.md).",
    ]
    if bare in vector and mem in vector:
        floor, ours = vector[bare], vector[mem]
        floor_ms, ours_ms = floor.server_ms(), ours.server_ms()
        if floor_ms and ours_ms:
            lines += [
                "",
                f"The vector step's floor (a FastAPI endpoint that parses the same 64-item "
                f"body and answers a constant of the same size) served "
                f"{floor.rate * 64:,.0f} env-steps/s at {floor_ms:.3f} ms of server CPU a "
                f"request ({64e3 / floor_ms:,.0f} per CPU-second); ours "
                f"{ours.rate * 64:,.0f} at {ours_ms:.3f} ms ({ours_ms / floor_ms:.1f}× the "
                f"floor's CPU).",
            ]
    step_us, bare_us = cast(float, profile["step"]), cast(float, profile["bare"])
    lines += [
        "",
        f"In-process (the ASGI apps called directly, no sockets): the bare endpoint "
        f"{bare_us:.0f} µs a request, our step {step_us:.0f} µs ({step_us / bare_us:.2f}×; "
        f"by layer in [benchmarks](../benchmarks.md)), `POST /v1/steps` with 64 environments "
        f"{profile['vector']:.0f} µs. Micro-batching: {decision}.",
    ]
    return "\n".join(lines) + "\n"
