"""Padded bags in memory, and batches that waste little on padding.

Holds :class:`Bags` (observations (N, T, D), lengths (N,), returns (N,), optional true
per-step rewards (N, T), optional ``has_return`` mask (N,)) and :func:`length_bucketed_batches`.
A bag without a return label (one that only a preference or a rating refers to, or a bag of
another split that a validation or test pair borrows) has ``has_return`` false and a NaN
return: the return loss and the return MSE skip it. Lunar Lander episodes run from
a few dozen to 500 steps; sorting each shuffled chunk by length before cutting it into
batches, and trimming every batch to its longest bag, keeps the LSTM from stepping through
padding.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["Bags", "length_bucketed_batches"]


@dataclass(frozen=True)
class Bags:
    """A set of bags; ``rewards`` (the oracle's, for evaluation only) may be absent.

    ``has_return`` (N,) marks the bags whose return is a label (``None``: every bag's); the
    others' ``returns`` entries are NaN and never used.
    """

    observations: NDArray[np.float32]  # N,T,D
    lengths: NDArray[np.int64]  # N
    returns: NDArray[np.float32]  # N
    rewards: NDArray[np.float32] | None = None  # N,T
    has_return: NDArray[np.bool_] | None = None  # N

    def __post_init__(self) -> None:
        n = len(self.observations)
        if self.observations.ndim != 3:
            raise ValueError(f"observations must be (N, T, D), got {self.observations.shape}")
        if self.lengths.shape != (n,) or self.returns.shape != (n,):
            raise ValueError("lengths and returns need one entry per bag")
        if n and (self.lengths.min() < 1 or self.lengths.max() > self.observations.shape[1]):
            raise ValueError("every bag length must be between 1 and the padded length T")
        if self.has_return is not None and self.has_return.shape != (n,):
            raise ValueError("has_return needs one entry per bag")

    def __len__(self) -> int:
        return len(self.observations)

    def subset(self, index: NDArray[np.int64]) -> Bags:
        return Bags(
            self.observations[index],
            self.lengths[index],
            self.returns[index],
            None if self.rewards is None else self.rewards[index],
            None if self.has_return is None else self.has_return[index],
        )

    @property
    def all_returns(self) -> bool:
        """Whether every bag's return is a label."""
        return self.has_return is None or bool(self.has_return.all())

    def return_index(self) -> NDArray[np.int64]:
        """The indices of the bags whose return is a label, in order."""
        if self.has_return is None:
            return np.arange(len(self), dtype=np.int64)
        return np.flatnonzero(self.has_return).astype(np.int64)

    def valid_steps(self) -> NDArray[np.float32]:
        """Every observation inside its bag's length, (Σ lengths, D): for fitting normalisers."""
        mask = np.arange(self.observations.shape[1])[None, :] < self.lengths[:, None]
        return self.observations[mask]

    def batch(self, index: NDArray[np.int64]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Tensors for the bags in ``index``, trimmed to the longest of them."""
        lengths = self.lengths[index]
        T = int(lengths.max())
        x = torch.from_numpy(np.ascontiguousarray(self.observations[index, :T]))  # B,T,D
        return x, torch.from_numpy(lengths), torch.from_numpy(self.returns[index])


def length_bucketed_batches(
    lengths: NDArray[np.int64], batch_size: int, rng: np.random.Generator, *, chunk: int = 32
) -> Iterator[NDArray[np.int64]]:
    """Shuffled batches of indices, each drawn from bags of similar length.

    The order is random at two levels (which bags share a chunk of ``chunk`` batches, and
    the order of the batches), so gradient noise stays close to plain shuffling.
    """
    order = rng.permutation(len(lengths))
    span = batch_size * chunk
    batches = []
    for start in range(0, len(order), span):
        part = order[start : start + span]
        part = part[np.argsort(lengths[part], kind="stable")]
        batches += [part[i : i + batch_size] for i in range(0, len(part), batch_size)]
    for k in rng.permutation(len(batches)):
        yield batches[k]
