"""The micro-batcher on its own: one model call per model version and turn, each waiter
gets its own row, and a failing call fails every waiter instead of stranding one."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from spectator.models import load_checkpoint
from spectator.service.batcher import MicroBatcher
from spectator.service.served_model import ServedModel


@pytest.fixture
def served(checkpoint_dir: Path) -> ServedModel:
    return ServedModel.from_checkpoint(
        load_checkpoint(checkpoint_dir / "key-csc" / "v1.safetensors")
    )


def test_rows_of_one_turn_share_one_call(served: ServedModel, rng: np.random.Generator) -> None:
    sizes: list[int] = []
    batcher = MicroBatcher(0.0, 64, sizes.append)
    x = rng.uniform(size=(5, 2)).astype(np.float32)
    h, c, prev = served.stepper.initial_state(5)

    async def go() -> list[tuple[np.ndarray, ...]]:
        return await asyncio.gather(
            *(
                batcher.step(served, x[i : i + 1], h[i : i + 1], c[i : i + 1], prev[i : i + 1])
                for i in range(5)
            )
        )

    results = asyncio.run(go())
    assert sizes == [5]
    expected = served.step(x, h, c, prev)
    for i, result in enumerate(results):
        for got, want in zip(result, expected, strict=True):  # rewards, h, c, prev
            np.testing.assert_allclose(got, want[i : i + 1], atol=1e-6, rtol=1e-6)


def test_a_full_batch_flushes_at_once_and_errors_reach_every_waiter(served: ServedModel) -> None:
    sizes: list[int] = []
    batcher = MicroBatcher(10.0, 2, sizes.append)  # a long window: only max_batch flushes
    h, c, prev = served.stepper.initial_state(1)

    async def go() -> list[object]:
        good = [batcher.step(served, np.zeros((1, 2), np.float32), h, c, prev) for _ in range(2)]
        bad = [batcher.step(served, np.zeros((1, 3), np.float32), h, c, prev) for _ in range(2)]
        return await asyncio.wait_for(asyncio.gather(*good, *bad, return_exceptions=True), 5)

    out = asyncio.run(go())
    assert sizes == [2, 2]
    assert all(isinstance(o, tuple) for o in out[:2])
    assert all(isinstance(o, ValueError) for o in out[2:])
