"""Micro-batching: concurrent single-step requests on one model version, one model call.

Holds :class:`MicroBatcher`. A request that steps one session by one observation hands
(x, h, c, prev) to :meth:`MicroBatcher.step` and awaits; the first request for a model
version schedules a flush after ``window_s`` (0: at the next turn of the event loop, i.e.
after every request whose bytes arrived in the same poll), a full batch flushes at once.
The flush stacks the rows (B, D), makes one :meth:`ServedModel.step` call, and resolves
each request's future with its row of the result. For an ensemble the call is
:meth:`ServedModel.step_with_std`, and each row carries its reward's std too
(:meth:`MicroBatcher.step_with_std`); a single model's call is the plain step.

Whether this pays is measured, not assumed: on this machine a numpy step of 64 sessions
costs about 1.3× one session (``benchmarks/service.py`` prints both), but the HTTP
work per request is ten times the model's, so the gain is bounded; the setting
``SPECTATOR_MICROBATCH`` turns it on (see docs/benchmarks.md for the decision).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spectator.service.served_model import F32, ServedModel

__all__ = ["MicroBatcher"]

_Result = tuple[F32, F32, F32, F32]
#: rewards, reward_std (None for a single model), h, c, prev.
_StdResult = tuple[F32, F32 | None, F32, F32, F32]


@dataclass
class _Pending:
    model: ServedModel
    rows: list[tuple[F32, F32, F32, F32]] = field(default_factory=list)
    futures: list[asyncio.Future[_StdResult]] = field(default_factory=list)
    timer: asyncio.Handle | asyncio.TimerHandle | None = None


class MicroBatcher:
    """Gathers one-session steps per model version; see the module docstring."""

    def __init__(
        self,
        window_s: float,
        max_batch: int,
        on_batch: Callable[[int], None] | None = None,
    ) -> None:
        self.window_s = window_s
        self.max_batch = max_batch
        self.on_batch = on_batch
        self._pending: dict[int, _Pending] = {}

    async def step(self, model: ServedModel, x: F32, h: F32, c: F32, prev: F32) -> _Result:
        """x (1, D), h/c (1, H), prev (1,) → rewards (1,), h, c, prev (this session's row)."""
        r, _, h, c, prev = await self._enqueue(model, x, h, c, prev)
        return r, h, c, prev

    async def step_with_std(
        self, model: ServedModel, x: F32, h: F32, c: F32, prev: F32
    ) -> _StdResult:
        """:meth:`step`, with the reward's std (1,) after the rewards: an ensemble's, None
        for a single model."""
        return await self._enqueue(model, x, h, c, prev)

    def _enqueue(
        self, model: ServedModel, x: F32, h: F32, c: F32, prev: F32
    ) -> asyncio.Future[_StdResult]:
        loop = asyncio.get_running_loop()
        key = id(model)
        pending = self._pending.get(key)
        if pending is None:
            pending = self._pending[key] = _Pending(model)
            if self.window_s > 0:
                pending.timer = loop.call_later(self.window_s, self._flush, key)
            else:
                pending.timer = loop.call_soon(self._flush, key)
        future: asyncio.Future[_StdResult] = loop.create_future()
        pending.rows.append((x, h, c, prev))
        pending.futures.append(future)
        if len(pending.rows) >= self.max_batch:
            self._flush(key)
        return future

    def _flush(self, key: int) -> None:
        pending = self._pending.pop(key, None)
        if pending is None:
            return
        if pending.timer is not None:
            pending.timer.cancel()
        size = len(pending.rows)
        if self.on_batch is not None:
            self.on_batch(size)
        try:
            model = pending.model
            if size == 1:
                xs, hs, cs, ps = pending.rows[0]
            else:
                xs, hs, cs, ps = (
                    np.concatenate(parts) for parts in zip(*pending.rows, strict=True)
                )
            std: F32 | None = None
            if model.ensemble:
                r, std, h, c, p = model.step_with_std(xs, hs, cs, ps)  # B,D → B
            else:
                r, h, c, p = model.step(xs, hs, cs, ps)  # B,D → B
            if size == 1:
                results: list[_StdResult] = [(r, std, h, c, p)]
            else:
                results = [
                    (
                        r[i : i + 1],
                        None if std is None else std[i : i + 1],
                        h[i : i + 1],
                        c[i : i + 1],
                        p[i : i + 1],
                    )
                    for i in range(size)
                ]
        except Exception as exc:  # resolve every waiter, never strand one
            for future in pending.futures:
                if not future.done():
                    future.set_exception(exc)
            return
        for future, result in zip(pending.futures, results, strict=True):
            if not future.done():
                future.set_result(result)
