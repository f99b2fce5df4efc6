"""A generated MIL dataset in memory and on disk: one compressed ``.npz`` plus a JSON sidecar.

Holds :class:`Dataset` (padded arrays and metadata), :class:`GeneratedBags` (the arrays a
generator produces, before metadata), :func:`save_dataset`, :func:`load_dataset`,
:func:`sidecar_path`, :func:`split_indices` (the seeded 80/10/10 split) and
:class:`DatasetError`.

File layout (``FORMAT_VERSION`` 1), N bags, T the longest bag, D features, H hidden size:

=============== ============ ======== ====================================================
array           shape        dtype    meaning
=============== ============ ======== ====================================================
observations    (N, T, D)    float32  the states s_t, zero past a bag's length
rewards         (N, T)       float32  the oracle's R(s_t, h_{t+1}), zero past the length
hidden          (N, T, H)    float32  the oracle's h_{t+1}, zero past the length
returns         (N,)         float64  the bag labels: the float64 sum of ``rewards``
lengths         (N,)         int64    valid steps per bag
outcomes        (N,)         int64    the outcome class (flat index; 0 for toy sets)
metadata_json   ()           str      the metadata, also written to the ``.json`` sidecar
=============== ============ ======== ====================================================

The sidecar (same name, ``.json``) holds the generator config, seed, code revision, class
histogram and return statistics, for people and tools; :func:`load_dataset` reads the copy
embedded in the ``.npz``, so the array file alone is complete.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "FORMAT_VERSION",
    "Dataset",
    "DatasetError",
    "GeneratedBags",
    "load_dataset",
    "save_dataset",
    "sidecar_path",
    "split_indices",
]

FORMAT_VERSION = 1
_ARRAYS = ("observations", "rewards", "hidden", "returns", "lengths", "outcomes")


class DatasetError(ValueError):
    """A dataset file that is missing, unreadable or inconsistent."""


@dataclass(frozen=True)
class GeneratedBags:
    """What a generator returns: the padded arrays of :class:`Dataset`, and how many it tried."""

    observations: NDArray[np.float32]
    rewards: NDArray[np.float32]
    hidden: NDArray[np.float32]
    lengths: NDArray[np.int64]
    outcomes: NDArray[np.int64]
    tried: int


@dataclass(frozen=True)
class Dataset:
    """Bags of one task, zero-padded to the longest (see the module docstring for shapes).

    Attributes:
        task: the task name.
        observations, rewards, hidden, returns, lengths, outcomes: the arrays.
        metadata: generator config, seed, code revision, class histogram, names.
    """

    task: str
    observations: NDArray[np.float32]
    rewards: NDArray[np.float32]
    hidden: NDArray[np.float32]
    returns: NDArray[np.float64]
    lengths: NDArray[np.int64]
    outcomes: NDArray[np.int64]
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n, t = self.observations.shape[:2] if self.observations.ndim == 3 else (-1, -1)
        expected = {
            "observations": (n, t),
            "rewards": (n, t),
            "hidden": (n, t),
            "returns": (n,),
            "lengths": (n,),
            "outcomes": (n,),
        }
        for name, lead in expected.items():
            shape = getattr(self, name).shape
            if n < 0 or shape[: len(lead)] != lead:
                raise DatasetError(
                    f"inconsistent dataset: {name} has shape {shape}, expected {lead}…"
                )
        if self.lengths.size and (self.lengths.min() < 1 or self.lengths.max() > t):
            raise DatasetError(f"bag lengths must lie in [1, {t}]")

    @classmethod
    def from_bags(cls, task: str, bags: GeneratedBags, metadata: Mapping[str, Any]) -> Dataset:
        """A dataset whose returns are the float64 sums of the bags' rewards."""
        returns = bags.rewards.astype(np.float64).sum(axis=1)
        return cls(
            task=task,
            observations=bags.observations,
            rewards=bags.rewards,
            hidden=bags.hidden,
            returns=returns,
            lengths=bags.lengths,
            outcomes=bags.outcomes,
            metadata=dict(metadata),
        )

    def __len__(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def obs_names(self) -> tuple[str, ...]:
        """The observation feature names recorded by the generator."""
        return tuple(self.metadata.get("obs_names", ()))

    def bag(self, i: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Bag ``i`` without padding: observations ``(L, D)`` and rewards ``(L,)``."""
        n = int(self.lengths[i])
        return self.observations[i, :n], self.rewards[i, :n]

    def subset(self, indices: ArrayLike) -> Dataset:
        """The bags at ``indices`` (a split, say), sharing the metadata."""
        idx = np.asarray(indices, dtype=np.int64)
        return Dataset(
            task=self.task,
            observations=self.observations[idx],
            rewards=self.rewards[idx],
            hidden=self.hidden[idx],
            returns=self.returns[idx],
            lengths=self.lengths[idx],
            outcomes=self.outcomes[idx],
            metadata=self.metadata,
        )

    def class_counts(self) -> dict[int, int]:
        """How many bags fall in each outcome class that occurs."""
        classes, counts = np.unique(self.outcomes, return_counts=True)
        return {int(c): int(k) for c, k in zip(classes, counts, strict=True)}


def sidecar_path(path: str | Path) -> Path:
    """The JSON sidecar next to a dataset file: ``data/key.npz`` → ``data/key.json``."""
    return Path(path).with_suffix(".json")


def save_dataset(dataset: Dataset, path: str | Path) -> Path:
    """Writes ``path`` (compressed ``.npz``) and its JSON sidecar; returns the ``.npz`` path.

    The arrays are written to ``<path>.tmp`` first and renamed, so an interrupted run never
    leaves a truncated dataset under the final name.
    """
    out = Path(path)
    if out.suffix != ".npz":
        raise DatasetError(f"dataset files end in .npz, got {out}")
    meta = dict(dataset.metadata)
    meta.setdefault("format_version", FORMAT_VERSION)
    meta["task"] = dataset.task
    meta_json = json.dumps(meta, indent=2, sort_keys=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    arrays = {name: getattr(dataset, name) for name in _ARRAYS}
    with open(tmp, "wb") as f:
        np.savez_compressed(f, metadata_json=np.array(meta_json), **arrays)
    os.replace(tmp, out)
    sidecar_path(out).write_text(meta_json + "\n", encoding="utf-8")
    return out


def load_dataset(path: str | Path) -> Dataset:
    """Reads a dataset written by :func:`save_dataset` (never unpickles anything)."""
    src = Path(path)
    if not src.is_file():
        raise DatasetError(f"no dataset at {src}: run `spectator data generate TASK --out {src}`")
    try:
        with np.load(src, allow_pickle=False) as z:
            missing = [n for n in (*_ARRAYS, "metadata_json") if n not in z.files]
            if missing:
                raise DatasetError(
                    f"{src} is not a Spectator dataset: missing {', '.join(missing)}"
                )
            arrays = {name: z[name] for name in _ARRAYS}
            meta = json.loads(str(z["metadata_json"]))
    except (OSError, ValueError) as exc:
        if isinstance(exc, DatasetError):
            raise
        raise DatasetError(f"cannot read {src} as a dataset: {exc}") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{src} has format version {meta.get('format_version')!r}; "
            f"this code reads version {FORMAT_VERSION}: regenerate it"
        )
    dataset = Dataset(task=str(meta["task"]), metadata=meta, **arrays)
    if not np.allclose(dataset.returns, dataset.rewards.astype(np.float64).sum(axis=1)):
        raise DatasetError(f"{src} is corrupt: its returns are not the sums of its rewards")
    return dataset


def split_indices(
    n: int, seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """A seeded random split of ``range(n)`` into train / validation / test (sorted indices).

    The sizes are ``round(0.8 n)`` and ``round(0.1 n)``, the test split taking the rest;
    the same ``(n, seed)`` always gives the same split.
    """
    if n < 3:
        raise ValueError(f"need at least 3 bags to split, got {n}")
    if len(fractions) != 3 or min(fractions) <= 0 or abs(sum(fractions) - 1.0) > 1e-9:
        raise ValueError(f"fractions must be three positive numbers summing to 1, got {fractions}")
    order = np.random.default_rng(seed).permutation(n)
    n_train = round(fractions[0] * n)
    n_val = max(1, round(fractions[1] * n))
    n_train = min(n_train, n - n_val - 1)
    train, val, test = np.split(order, [n_train, n_train + n_val])
    return np.sort(train), np.sort(val), np.sort(test)
