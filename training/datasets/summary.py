"""Summaries of a dataset for people: its class histogram and return statistics.

Holds :func:`class_histogram` (``{class label: count}``), :func:`return_statistics`
(returns, lengths, per-step rewards) and :func:`format_summary`, the text that
``spectator data describe`` prints.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from spectator.training.datasets.dataset import Dataset
from spectator.training.datasets.outcomes import OUTCOME_SPACES

__all__ = ["class_histogram", "format_summary", "return_statistics"]

_FULL_TABLE_MAX = 24  # class spaces up to this size are printed in full


def class_histogram(dataset: Dataset) -> dict[str, int]:
    """Bags per occurring outcome class, by label (``{"all": N}`` for the toy sets)."""
    space = OUTCOME_SPACES.get(dataset.task)
    if space is None:
        return {"all": len(dataset)}
    return {space.label(c): k for c, k in sorted(dataset.class_counts().items())}


def _stats(values: np.ndarray[Any, Any]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return {
        "mean": round(float(v.mean()), 4),
        "std": round(float(v.std()), 4),
        "min": round(float(v.min()), 4),
        "q25": round(float(q25), 4),
        "median": round(float(q50), 4),
        "q75": round(float(q75), 4),
        "max": round(float(v.max()), 4),
    }


def return_statistics(dataset: Dataset) -> dict[str, dict[str, float]]:
    """Statistics of the bag returns, the bag lengths and the per-step rewards (valid steps)."""
    valid = np.arange(dataset.rewards.shape[1])[None, :] < dataset.lengths[:, None]
    return {
        "returns": _stats(dataset.returns),
        "lengths": _stats(dataset.lengths),
        "rewards": _stats(dataset.rewards[valid]),
    }


def _row(name: str, s: dict[str, float]) -> str:
    cells = "  ".join(f"{k} {s[k]:.4g}" for k in ("mean", "std", "min", "median", "max"))
    return f"  {name:<8} {cells}"


def format_summary(dataset: Dataset, *, top: int = 10) -> str:
    """A few lines for a terminal: size, generator, return statistics, class histogram."""
    meta = dataset.metadata
    gen = meta.get("generator", {})
    lines = [
        f"task        {dataset.task}",
        f"bags        {len(dataset)}  (max length {dataset.observations.shape[1]}, "
        f"{dataset.observations.shape[2]} features: {', '.join(dataset.obs_names)})",
        f"generator   {gen.get('kind', '?')}  seed {meta.get('seed')}  "
        f"simulated {meta.get('trajectories_simulated', '?')}  "
        f"in {meta.get('wall_time_s', '?')} s",
        f"code        {meta.get('code_revision', 'unknown')}"
        + ("  (uncommitted changes)" if meta.get("code_dirty") else ""),
        "statistics",
    ]
    stats = return_statistics(dataset)
    lines += [_row(name, stats[name]) for name in ("returns", "lengths", "rewards")]
    space = OUTCOME_SPACES.get(dataset.task)
    if space is None:
        return "\n".join(lines)
    counts = dataset.class_counts()
    caps = space.caps(int(meta.get("n_bags", len(dataset))))
    at_cap = sum(1 for c, k in counts.items() if k >= caps[c])
    lines.append(
        f"classes     {len(counts)} of {space.n_classes} occupied ({' × '.join(space.axes)}), "
        f"{at_cap} at their cap; bags per occupied class min {min(counts.values())} "
        f"median {int(np.median(list(counts.values())))} max {max(counts.values())}"
    )
    width = max(len(space.label(c)) for c in counts)
    if space.n_classes <= _FULL_TABLE_MAX:
        shown = sorted(counts)
    else:
        shown = sorted(counts, key=lambda c: (-counts[c], c))[:top]
        lines.append(f"  the {len(shown)} most common classes:")
    for c in shown:
        lines.append(f"  {space.label(c):<{width}}  {counts[c]:>6}  (cap {caps[c]})")
    if len(space.axes) > 1 and space.n_classes > _FULL_TABLE_MAX:
        index = np.unravel_index(dataset.outcomes, space.shape)
        for axis, labels, values in zip(space.axes, space.labels, index, strict=True):
            hist = np.bincount(values, minlength=len(labels))
            nonzero = ", ".join(f"{labels[i]}:{k}" for i, k in enumerate(hist) if k)
            lines.append(f"  marginal {axis}: {nonzero}")
    return "\n".join(lines)
