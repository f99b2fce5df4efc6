"""In-process measurements for the service benchmark: where a step's server time goes, and
what an idle session costs in memory.

:func:`asgi_profile` calls the ASGI apps directly (no sockets, no uvicorn), so what it
measures is the app's own work per request: the bare FastAPI endpoint, our step endpoint,
``POST /v1/steps`` with 64 environments, and a cProfile of the step endpoint split into
layers (the ASGI entry and the fast path, our session rules, the model maths, body parsing,
the response). :func:`vector_stages` splits ``POST /v1/steps`` with 64 environments into its
stages by CPU time (timers around the functions that do them, not a profiler's, whose
overhead per call would swamp the per-environment work).

:func:`session_memory` creates sessions in the in-memory store through the service and
measures the Python heap they hold with tracemalloc, idle (fresh) and after one step (the
stored answer for retries).
"""

from __future__ import annotations

import asyncio
import cProfile
import pstats
import time
import tracemalloc
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

__all__ = ["asgi_profile", "session_memory", "vector_stages"]

_Call = Callable[[], Awaitable[None]]


def _asgi_call(app: Any, path: str, body: bytes) -> _Call:
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "root_path": "",
        "query_string": b"",
        "headers": [
            (b"host", b"127.0.0.1"),
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
        ],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
        "state": {},
    }
    message = {"type": "http.request", "body": body, "more_body": False}

    async def receive() -> dict[str, Any]:
        return message

    async def send(_: dict[str, Any]) -> None:
        return None

    async def call() -> None:
        await app(dict(scope), receive, send)

    return call


def _layers(stats: pstats.Stats) -> list[tuple[str, float]]:
    """Share of the profiled time in each layer of a step request (the fast path,
    spectator.service.api.fast_steps, answers it)."""
    rows = stats.stats  # type: ignore[attr-defined]
    total = sum(row[2] for row in rows.values())

    def cum(path: str, name: str) -> float:
        return sum(r[3] for (f, _, fn), r in rows.items() if f.endswith(path) and fn == name)

    def builtin(name: str) -> float:
        return sum(r[3] for (f, _, fn), r in rows.items() if f == "~" and name in fn)

    maths = cum("models/numpy_step.py", "step")
    rules = cum("service/sessions.py", "step") - maths
    parse = builtin("validate_json")
    response = builtin("orjson.dumps")
    return [
        (
            "ASGI entry (FastAPI's and Starlette's __call__, error middleware) and the fast "
            "path's reading, checks, metrics and sending",
            total - rules - maths - parse - response,
        ),
        ("session rules, record packing, store (spectator.service.sessions)", rules),
        ("model maths (models.NumpyStepper.step)", maths),
        ("body parsing and validation (pydantic)", parse),
        ("response (orjson)", response),
    ]


def asgi_profile(models_dir: Path, n: int = 3000) -> dict[str, Any]:
    """µs per request of the bare app and of our step endpoint, and a profile by package."""
    from benchmarks.service_bare import app as bare
    from spectator.service import Settings, create_app

    app = create_app(Settings(models_dir=models_dir, poll_interval_s=0))
    state = app.state.spectator
    state.registry.scan()

    async def run() -> dict[str, Any]:
        rec = await state.sessions.create("key-csc", None, False)
        t_box = [0]
        step_path = f"/v1/sessions/{rec.session_id}/steps"

        async def step() -> None:
            body = b'{"t":%d,"observations":[[0.31,0.62]]}' % t_box[0]
            t_box[0] += 1
            await _asgi_call(app, step_path, body)()

        bare_call = _asgi_call(bare, "/bare/x", b'{"t":0,"observations":[[0.31,0.62]]}')
        envs = [(await state.sessions.create("key-csc", None, False)).session_id for _ in range(64)]
        v_box = [0]

        async def vector() -> None:
            items = ",".join(
                f'{{"session_id":"{s}","t":{v_box[0]},"observation":[0.31,0.62]}}' for s in envs
            )
            v_box[0] += 1
            await _asgi_call(app, "/v1/steps", ('{"items":[' + items + "]}").encode())()

        out: dict[str, Any] = {}
        for name, call in (("bare", bare_call), ("step", step), ("vector", vector)):
            for _ in range(300):
                await call()
            count = n if name != "vector" else max(n // 20, 20)
            t0 = time.perf_counter()
            for _ in range(count):
                await call()
            out[name] = (time.perf_counter() - t0) / count * 1e6
        profiler = cProfile.Profile()
        profiler.enable()
        for _ in range(n):
            await step()
        profiler.disable()
        stats = pstats.Stats(profiler)
        total = sum(row[2] for row in stats.stats.values())  # type: ignore[attr-defined]
        out["profile"] = [(k, v / total) for k, v in _layers(stats)]
        return out

    return asyncio.run(run())


def vector_stages(models_dir: Path, n: int = 300, envs: int = 64) -> list[tuple[str, float]]:
    """Where ``POST /v1/steps`` with ``envs`` environments spends its server time: CPU µs per
    request (this thread's CPU time, so that other processes' load is not counted) in each
    stage of the one pass, by timers around the functions that do them, and in the rest (the
    ASGI entry, the fast path's reading, checks, metrics and sending, the pass's own loop).
    The ASGI app is called directly, as in :func:`asgi_profile`."""
    from spectator.models import numpy_step
    from spectator.service import Settings, create_app, sessions, vector_step
    from spectator.service.api import fast_steps
    from spectator.service.memory_store import MemorySessionStore

    clock = time.thread_time
    spent: dict[str, float] = {}
    patched: list[tuple[Any, str, Any]] = []

    def timed(owner: Any, name: str, stage: str) -> None:
        original = owner.__dict__[name]
        function = original.__func__ if isinstance(original, staticmethod) else original

        if asyncio.iscoroutinefunction(function):

            async def wrapper_async(*args: Any, **kwargs: Any) -> Any:
                t0 = clock()
                try:
                    return await function(*args, **kwargs)
                finally:
                    spent[stage] = spent.get(stage, 0.0) + clock() - t0

            wrapper: Any = wrapper_async
        else:

            def wrapper_sync(*args: Any, **kwargs: Any) -> Any:
                t0 = clock()
                try:
                    return function(*args, **kwargs)
                finally:
                    spent[stage] = spent.get(stage, 0.0) + clock() - t0

            wrapper = wrapper_sync
        patched.append((owner, name, original))
        setattr(
            owner, name, staticmethod(wrapper) if isinstance(original, staticmethod) else wrapper
        )

    app = create_app(Settings(models_dir=models_dir, poll_interval_s=0))
    state = app.state.spectator
    state.registry.scan()
    parse = "body parsing (orjson, the schema's checks over each column)"
    model = "model maths (NumpyStepper.step, B = 64)"
    stages = [
        (fast_steps, "vector_columns", parse),
        (sessions.SessionService, "valid_ids", "session ids checked, records' copies read"),
        (MemorySessionStore, "peek_many", "session ids checked, records' copies read"),
        (numpy_step.NumpyStepper, "step", model),
        (sessions.SessionService, "advanced_rows", "new records (one object per session)"),
        (vector_step.VectorStep, "_pass_maths", "arrays, digests, packing (the rest of the maths)"),
        (MemorySessionStore, "advance_many", "store write (advance_many: check-and-set each)"),
        (fast_steps, "vector_json", "response JSON"),
    ]

    async def run() -> list[tuple[str, float]]:
        ids = [
            (await state.sessions.create("key-csc", None, False)).session_id for _ in range(envs)
        ]
        items = ",".join(f'{{"session_id":"{s}","t":%d,"observation":[0.31,0.62]}}' for s in ids)
        bodies = [
            ("{" + f'"items":[{items.replace("%d", str(t))}]' + "}").encode() for t in range(2 * n)
        ]
        calls = [_asgi_call(app, "/v1/steps", body) for body in bodies]
        for call in calls[: n // 2]:
            await call()
        for owner, name, stage in stages:
            timed(owner, name, stage)
        try:
            t0 = clock()
            for call in calls[n // 2 : n // 2 + n]:
                await call()
            total = clock() - t0
        finally:
            for owner, name, original in reversed(patched):
                setattr(owner, name, original)
        # Nested stages: the maths' own share is what its inner stages leave.
        spent[stages[5][2]] -= spent.get(model, 0.0) + spent.get(stages[4][2], 0.0)
        out = [(stage, value / n * 1e6) for stage, value in spent.items()]
        rest = total / n * 1e6 - sum(v for _, v in out)
        out.append(("the rest: ASGI entry, the fast path's reading, metrics and sending", rest))
        out.append(("total", total / n * 1e6))
        return out

    return asyncio.run(run())


def session_memory(models_dir: Path, n: int = 20_000) -> dict[str, float]:
    """Bytes of Python heap per session in the in-memory store: idle, and after one step."""
    from spectator.service.api.state import AppState
    from spectator.service.settings import Settings

    state = AppState.build(Settings(models_dir=models_dir, max_sessions=n + 1))
    state.registry.scan()

    async def run() -> dict[str, float]:
        sessions = state.sessions
        await sessions.create("key-csc", None, False)  # warm every code path first
        tracemalloc.start()
        before = tracemalloc.take_snapshot()
        ids = [(await sessions.create("key-csc", None, False)).session_id for _ in range(n)]
        idle = tracemalloc.take_snapshot()
        for sid in ids:
            await sessions.step(sid, 0, [[0.31, 0.62]])
        stepped = tracemalloc.take_snapshot()
        tracemalloc.stop()

        def grown(a: tracemalloc.Snapshot, b: tracemalloc.Snapshot) -> float:
            stats = b.compare_to(a, "filename")
            return sum(s.size_diff for s in stats) / n

        del ids  # held only to keep the measurement honest about what sessions reference
        return {"idle": grown(before, idle), "stepped": grown(before, stepped), "n": n}

    return asyncio.run(run())
