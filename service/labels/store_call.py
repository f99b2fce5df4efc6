"""Calling a label-database store from the event loop: :func:`in_thread`.

The stores are synchronous (a commit waits for its fsync); :func:`in_thread` runs a call in
a worker thread, so the event loop that answers steps never waits on the disk, and turns
:class:`~spectator.service.labels.label_store.LabelStoreUnavailableError` into the 503
problem every label route answers with.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any, TypeVar

from spectator.service.labels.label_store import LabelStoreUnavailableError
from spectator.service.problem import ProblemError

__all__ = ["in_thread", "unavailable_problem"]

T = TypeVar("T")


def unavailable_problem(exc: LabelStoreUnavailableError) -> ProblemError:
    """The 503 for a label database that does not answer."""
    return ProblemError(
        "label-store-unavailable",
        f"the label store is unavailable ({exc}); nothing was stored: retry shortly "
        "with the same episode_id",
        headers={"Retry-After": "1"},
    )


async def in_thread(fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` in a worker thread; raises the 503 problem if the store is down."""
    try:
        return await asyncio.to_thread(fn, *args)
    except LabelStoreUnavailableError as exc:
        raise unavailable_problem(exc) from None
