"""Rank statistics for the uncertainty study: :func:`rankdata`, :func:`spearman`,
:func:`spearman_ci` and :func:`auroc`.

scipy is not a dependency of the project (and is not installed here), so the ranks are
numpy's: ties get the average of the ranks they span (scipy's ``rankdata(method="average")``),
Spearman's ρ is Pearson's correlation of those ranks (what ``scipy.stats.spearmanr`` computes),
and the AUROC is the Mann–Whitney U statistic over n₁·n₂, a tie counting one half.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["auroc", "rankdata", "spearman", "spearman_ci"]


def rankdata(values: ArrayLike) -> NDArray[np.float64]:
    """1-based ranks of a 1-D array, ties given the mean of the ranks they occupy.

    Example:
        >>> rankdata([10, 20, 20, 5]).tolist()
        [2.0, 3.5, 3.5, 1.0]
    """
    a = np.asarray(values, dtype=np.float64).ravel()
    if a.size == 0:
        return np.zeros(0)
    order = np.argsort(a, kind="mergesort")
    inverse = np.empty(a.size, dtype=np.int64)
    inverse[order] = np.arange(a.size)
    sorted_a = a[order]
    new_group = np.r_[True, sorted_a[1:] != sorted_a[:-1]]
    group = np.cumsum(new_group)[inverse]  # 1-based group of each value
    bounds = np.r_[np.flatnonzero(new_group), a.size]  # group g spans [bounds[g-1], bounds[g])
    ranks: NDArray[np.float64] = 0.5 * (bounds[group - 1] + 1 + bounds[group])
    return ranks


def _pearson(x: NDArray[np.float64], y: NDArray[np.float64]) -> float | None:
    dx, dy = x - x.mean(), y - y.mean()
    denominator = float(np.sqrt((dx * dx).sum() * (dy * dy).sum()))
    if denominator == 0.0:
        return None
    return float((dx * dy).sum() / denominator)


def spearman(x: ArrayLike, y: ArrayLike) -> float | None:
    """Spearman's rank correlation of two equal-length samples; ``None`` when either is
    constant (or has fewer than two values), where ρ is undefined."""
    a = np.asarray(x, dtype=np.float64).ravel()
    b = np.asarray(y, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"spearman needs samples of one length, got {a.size} and {b.size}")
    if a.size < 2:
        return None
    return _pearson(rankdata(a), rankdata(b))


def spearman_ci(
    x: ArrayLike,
    y: ArrayLike,
    *,
    groups: ArrayLike | None = None,
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float] | None:
    """A percentile bootstrap interval for :func:`spearman`.

    Without ``groups`` the pairs are resampled; with ``groups`` (one label per pair, e.g.
    the trajectory a step belongs to) whole groups are, so steps of one trajectory, which
    are not independent, stay together. ``None`` when no resample has a defined ρ.
    """
    a = np.asarray(x, dtype=np.float64).ravel()
    b = np.asarray(y, dtype=np.float64).ravel()
    rng = np.random.default_rng(seed)
    if groups is None:
        members = [np.array([i]) for i in range(a.size)]
    else:
        g = np.asarray(groups).ravel()
        _, codes = np.unique(g, return_inverse=True)
        order = np.argsort(codes, kind="stable")
        members = np.split(order, np.flatnonzero(np.diff(codes[order])) + 1)
    if len(members) < 2:
        return None
    sizes = np.array([len(m) for m in members])
    flat = np.concatenate(members)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    rhos = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(members), len(members))
        if groups is None:
            index = flat[pick]
        else:
            index = np.concatenate([flat[starts[p] : starts[p] + sizes[p]] for p in pick])
        rho = spearman(a[index], b[index])
        if rho is not None:
            rhos.append(rho)
    if not rhos:
        return None
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(rhos, [tail, 1.0 - tail])
    return float(low), float(high)


def auroc(positive: ArrayLike, negative: ArrayLike) -> float | None:
    """The probability that a score from ``positive`` exceeds one from ``negative`` (a tie
    counts ½): the area under the ROC curve of the score as a detector of the positives.
    ``None`` when either sample is empty."""
    p = np.asarray(positive, dtype=np.float64).ravel()
    n = np.asarray(negative, dtype=np.float64).ravel()
    if p.size == 0 or n.size == 0:
        return None
    ranks = rankdata(np.concatenate([p, n]))
    u = ranks[: p.size].sum() - p.size * (p.size + 1) / 2.0
    return float(u / (p.size * n.size))
