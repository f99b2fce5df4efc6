"""Large requests' work, off the event loop: :func:`in_thread`.

A worker serves every request on one event loop, so a request that computes for 50 ms
holds every other request for 50 ms. Requests whose body is over
``SPECTATOR_LARGE_BODY_BYTES`` (and session steps of more than a few dozen observations)
therefore parse, check, compute and serialise in a worker thread, while the session store
calls stay on the loop. Small requests, the latency-critical path, stay inline: a thread
hop costs more than their whole work.

The GIL still runs one thread's Python at a time, so two things keep the loop answering:

- large requests take turns in **one** thread (:data:`_EXECUTOR`): the loop competes for
  the GIL with one thread, not with one per large request;
- that thread's work is cut into short native calls (observations checked and responses
  serialised in chunks of rows: :data:`CHUNK_ROWS`, long session steps a few steps at a
  time), and between them it calls :func:`pace`, which, once :data:`PACE_S` of work has
  passed, lets go of the GIL for a moment so that the loop takes it. The interpreter's own
  switching is not enough: numpy and torch let go of the GIL for microseconds in many
  calls, and each time the thread takes it back before the waiting loop thread wakes,
  which restarts the loop's wait (measured: a loop of 41 ``observations`` calls, 9 ms,
  kept the loop out for all of it; with :func:`pace`, about 1 ms at most).
  ``spectator serve`` also shortens the interpreter's switch interval (docs/guide/service.md,
  "Performance").
"""

from __future__ import annotations

import asyncio
import functools
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import ParamSpec, TypeVar

__all__ = ["CHUNK_ROWS", "PACE_S", "in_thread", "pace"]

P = ParamSpec("P")
R = TypeVar("R")

#: Rows converted, checked or serialised by one native call in a large request's thread.
CHUNK_ROWS = 2048

#: Work between two hand-overs of the GIL in the large-request thread.
PACE_S = 0.001
#: How long :func:`pace` lets go of the GIL: long enough for the waiting loop thread to wake.
_PAUSE_S = 0.0001

_LOCK = threading.Lock()
_LOCAL = threading.local()
_EXECUTOR: ThreadPoolExecutor | None = None


def _executor() -> ThreadPoolExecutor:
    global _EXECUTOR
    with _LOCK:
        if _EXECUTOR is None:
            _EXECUTOR = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="spectator-large", initializer=_mark
            )
        return _EXECUTOR


def _mark() -> None:
    _LOCAL.last = time.perf_counter()


def pace() -> None:
    """In the large-request thread, after :data:`PACE_S` of work: a pause that lets the
    event loop take the GIL. Elsewhere (a small request inline on the loop): nothing."""
    last = getattr(_LOCAL, "last", None)
    if last is None:
        return
    now = time.perf_counter()
    if now - last >= PACE_S:
        time.sleep(_PAUSE_S)
        _LOCAL.last = time.perf_counter()


async def in_thread(fn: Callable[P, R], /, *args: P.args, **kwargs: P.kwargs) -> R:
    """``fn(*args, **kwargs)`` in the large-request thread; its exception is raised here."""
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(_executor(), functools.partial(fn, *args, **kwargs))
