"""What a session costs each session store, measured, beside what the byte budget counts.

Run: ``python -m benchmarks.session_memory`` (about a minute; Redis at ``SPECTATOR_REDIS_URL``,
default redis://127.0.0.1:6379/0, is measured too when it answers); ``--quick`` for a smaller
run that writes nothing. Writes the ``session_memory`` section of docs/benchmarks.md.

Sessions are created and stepped through the session service (``SessionService``, no HTTP),
on the shipped checkpoints: an idle ``key-csc`` session (fresh, and after one step), and a
``record: true`` ``lunar_lander-csc`` session (8 observations a step, H = 2) of 1,024 steps
sent as one request, as 2 requests of 1,024 (2,048 steps: the defect's case, and
``SPECTATOR_MAX_LABEL_STEPS``), and as 1,024 one-step requests. The stored answer (rewards and
hidden states of the last request, kept for retries) is 4 (1 + H) bytes a step of the last
request; recorded observations are 4 D bytes a step.

- **memory store**: the Python heap the sessions hold, by tracemalloc over N sessions (the
  difference before and after creating and stepping them, divided by N);
- **Redis store**: ``MEMORY USAGE`` (all samples) of every key of the test's prefix: each
  session's own keys plus its share of the shared ones (``active``, the budget's ``charges``
  and ``charged``), divided by N. Independent of other clients of the same server;
- **counted**: what ``SPECTATOR_MAX_SESSION_BYTES`` counts per session
  (``session_record.footprint``: packed record + recorded observations +
  ``SESSION_OVERHEAD_BYTES``), read back from the store's count.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tracemalloc
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import machine_line, markdown_table, write_section

__all__ = ["CASES", "Case", "main", "measure"]

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models" / "checkpoints"


@dataclass(frozen=True)
class Case:
    name: str
    model: str
    record: bool
    requests: tuple[int, ...]  # steps per request, in order
    n: int  # sessions measured (the quick run takes a tenth)


CASES = (
    Case("idle `key-csc` session (fresh)", "key-csc", False, (), 5000),
    Case("`key-csc` after one step", "key-csc", False, (1,), 5000),
    Case("recorded Lunar Lander, 1 × 1,024 steps", "lunar_lander-csc", True, (1024,), 200),
    Case("recorded Lunar Lander, 2 × 1,024 steps", "lunar_lander-csc", True, (1024, 1024), 200),
    Case("recorded Lunar Lander, 1,024 × 1 step", "lunar_lander-csc", True, (1,) * 1024, 20),
)


def _observations(total: int, dim: int) -> list[list[float]]:
    rng = np.random.default_rng(0)
    return (rng.standard_normal((total, dim)).astype(np.float32) * 0.3).tolist()


async def _open(state: Any, case: Case, obs: list[list[float]]) -> str:
    rec = await state.sessions.create(case.model, None, case.record)
    t = 0
    for n in case.requests:
        await state.sessions.step(rec.session_id, t, obs[t : t + n])
        t += n
    return str(rec.session_id)


async def _memory_case(state: Any, case: Case, n: int, obs: list[list[float]]) -> dict[str, float]:
    await _open(state, case, obs)  # every code path warm before measuring
    counted0 = await state.store.used_bytes()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    ids = [await _open(state, case, obs) for _ in range(n)]
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename")) / n
    counted = (await state.store.used_bytes() - counted0) / n
    for sid in ids:
        await state.store.delete(sid)
    return {"measured": grown, "counted": counted}


async def _redis_case(state: Any, case: Case, n: int, obs: list[list[float]]) -> dict[str, float]:
    import redis.asyncio as aioredis

    client = aioredis.Redis.from_url(state.settings.session_store)
    prefix = state.settings.redis_prefix
    try:
        ids = [await _open(state, case, obs) for _ in range(n)]
        total = 0
        async for key in client.scan_iter(match=f"{prefix}*", count=1000):
            total += int(await client.memory_usage(key, samples=0) or 0)
        counted = await state.store.used_bytes() / n
        for sid in ids:
            await state.store.delete(sid)
        return {"measured": total / n, "counted": counted}
    finally:
        async for key in client.scan_iter(match=f"{prefix}*", count=1000):
            await client.delete(key)
        await client.aclose()


def _state(**settings: Any) -> Any:
    from spectator.service.api.state import AppState
    from spectator.service.settings import Settings

    state = AppState.build(
        Settings(
            models_dir=MODELS,
            max_sessions=1_000_000,
            max_session_bytes=1 << 40,
            session_ttl_s=3600,
            **settings,
        )
    )
    state.registry.scan()
    return state


def _redis_url() -> str | None:
    import redis

    url = os.environ.get("SPECTATOR_REDIS_URL", "redis://127.0.0.1:6379/0")
    try:
        redis.Redis.from_url(url, socket_connect_timeout=1).ping()
    except (redis.RedisError, OSError):
        return None
    return url


def measure(quick: bool = False) -> dict[str, dict[str, dict[str, float]]]:
    """store → case name → {measured, counted} bytes per session."""
    obs = _observations(2048, 8)
    key_obs = [[0.31, 0.62]]
    out: dict[str, dict[str, dict[str, float]]] = {"memory": {}, "redis": {}}

    def case_obs(case: Case) -> list[list[float]]:
        return key_obs if case.model == "key-csc" else obs

    async def memory() -> None:
        state = _state()
        for case in CASES:
            n = max(case.n // (10 if quick else 1), 2)
            out["memory"][case.name] = await _memory_case(state, case, n, case_obs(case))
        await state.store.close()

    asyncio.run(memory())
    url = _redis_url()
    if url is not None:

        async def redis_run() -> None:
            prefix = f"spectator-bench:{uuid.uuid4().hex[:8]}:"
            for case in CASES:
                # A fresh prefix per case: the shared keys hold only this case's sessions.
                state = _state(session_store=url, redis_prefix=f"{prefix}{len(out['redis'])}:")
                n = max(case.n // (10 if quick else 2), 2)
                out["redis"][case.name] = await _redis_case(state, case, n, case_obs(case))
                await state.store.close()

        asyncio.run(redis_run())
    return out


def _kib(b: float) -> str:
    return f"{b:,.0f} B" if b < 10_000 else f"{b / 1024:,.1f} KiB"


def report(results: dict[str, dict[str, dict[str, float]]]) -> str:
    from spectator.service.session_record import SESSION_OVERHEAD_BYTES

    rows = []
    for case in CASES:
        mem = results["memory"][case.name]
        red = results["redis"].get(case.name)
        counted = mem["counted"]
        rows.append(
            [
                case.name,
                _kib(mem["measured"]),
                _kib(red["measured"]) if red else "not measured",
                _kib(counted),
                f"{(1 << 30) / counted:,.0f}",
            ]
        )
    table = markdown_table(
        [
            "session",
            "memory store (heap)",
            "Redis store (MEMORY USAGE)",
            "counted by the budget",
            "sessions in 1 GiB (default budget)",
        ],
        rows,
    )
    return (
        "## Session memory (`python -m benchmarks.session_memory`)\n\n"
        f"{machine_line()}\n\n"
        "Bytes one session holds in each store, measured, beside what the byte budget "
        "(`SPECTATOR_MAX_SESSION_BYTES`, default 1 GiB per store) counts for it: the packed "
        "record (the stored answer of the last request included: 4 (1 + H) bytes a step), the "
        "recorded observations (4 D bytes a step, at most `SPECTATOR_MAX_LABEL_STEPS`) and "
        f"{SESSION_OVERHEAD_BYTES} bytes of overhead (`session_record.footprint`). Memory "
        "store: tracemalloc over N sessions created and stepped through the session service. "
        "Redis: `MEMORY USAGE` of every key, shared ones included, over N sessions. Lunar "
        "Lander: `lunar_lander-csc`, D = 8, H = 2; `key-csc`: D = 2.\n\n"
        f"{table}\n"
        "The last column is what the default budget admits of each kind; idle sessions are "
        "bounded by `SPECTATOR_MAX_SESSIONS` (100,000) first.\n"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the sessions; no write")
    args = parser.parse_args(argv)
    body = report(measure(quick=args.quick))
    print(body)
    if not args.quick:
        write_section("session_memory", body)


if __name__ == "__main__":
    main()
