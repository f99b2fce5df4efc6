"""Labels out of the label store: reading them by URL, counting them, exporting a dataset.

Holds :func:`label_store_url`, :func:`read_labels` (→ :class:`LabelSet`), :func:`label_stats`,
:func:`labels_to_dataset`, :func:`export_labels`, :func:`task_of` and :class:`LabelReadError`.

The service writes labels; training reads them with SQLAlchemy directly, by URL, since neither
package imports the other. Both use the one declaration of the database in
:mod:`spectator.labelstore` (the table, the float32 encoding, the content digest, the engines);
docs/guide/retraining.md describes the table.

A dataset exported from labels has the format of :mod:`spectator.training.datasets` with two
conventions, recorded in its metadata (``"labels": true``, ``"rewards_known": false``):
per-step rewards are unknown, so each bag's return is credited to its last step (which keeps
``returns == rewards.sum(1)``, as :func:`~spectator.training.datasets.load_dataset` checks:
never use those rewards as ground truth), the oracle's hidden state is absent (H = 0), and the
outcome class is ``-1`` (unknown).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Engine, Row, func, inspect, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    DEFAULT_URL,
    EPISODES,
    LABEL_TABLE,
    LABELS,
    RETURNS,
    LabelDatabaseMissingError,
    content_digest,
    decode_observations,
    make_reader_engine,
    redact_url,
)
from spectator.training.datasets import Dataset, save_dataset

__all__ = [
    "LabelReadError",
    "LabelSet",
    "export_labels",
    "label_stats",
    "label_store_url",
    "labels_to_dataset",
    "read_labels",
    "task_label_stats",
    "task_of",
]


# -- reading ---------------------------------------------------------------------------------
class LabelReadError(RuntimeError):
    """The label store cannot be read, or holds a row that fails its digest."""


def label_store_url(url: str | None = None) -> str:
    """``url``, else ``SPECTATOR_LABEL_STORE``, else the server's default (``DEFAULT_URL``)."""
    return url or os.environ.get("SPECTATOR_LABEL_STORE") or DEFAULT_URL


def _engine(url: str) -> Engine:
    try:
        return make_reader_engine(url)
    except LabelDatabaseMissingError:
        raise LabelReadError(
            f"no label store at {url}: the server creates it with the first label "
            "(SPECTATOR_LABEL_STORE), or pass --labels URL"
        ) from None


def _has_table(engine: Engine) -> bool:
    return inspect(engine).has_table(LABEL_TABLE)


@dataclass(frozen=True)
class LabelSet:
    """The labels of one model, in the order they were stored."""

    model: str
    observations: list[NDArray[np.float32]]  # N × (T_i, D)
    returns: NDArray[np.float64]  # N
    episode_ids: list[str]
    sources: list[str]
    versions: NDArray[np.int64]  # N: the model version each was checked against
    created_at: NDArray[np.float64]  # N: unix seconds

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def obs_dim(self) -> int:
        return int(self.observations[0].shape[1]) if self.observations else 0

    def source_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for s in self.sources:
            counts[s] = counts.get(s, 0) + 1
        return dict(sorted(counts.items()))


def read_labels(
    url: str,
    model: str,
    *,
    sources: Sequence[str] = (),
    since: float | None = None,
    verify: bool = True,
) -> LabelSet:
    """Every label of ``model`` (``<task>-<arch>``) in the store at ``url``.

    Args:
        url: an SQLite or PostgreSQL URL (as ``SPECTATOR_LABEL_STORE``).
        model: the model name the labels were submitted for.
        sources: only these sources (all when empty).
        since: only labels stored at or after this unix time.
        verify: recompute every row's content digest and refuse a mismatch.
    """
    engine = _engine(url)
    try:
        if not _has_table(engine):
            return LabelSet(model, [], np.zeros(0), [], [], np.zeros(0, np.int64), np.zeros(0))
        query = select(LABELS).where(LABELS.c.model == model).order_by(LABELS.c.id)
        if sources:
            query = query.where(LABELS.c.source.in_(list(sources)))
        if since is not None:
            query = query.where(LABELS.c.created_at >= since)
        with engine.connect() as conn:
            rows = conn.execute(query).all()
    except SQLAlchemyError as exc:
        raise LabelReadError(f"cannot read labels from {redact_url(url)}: {exc}") from None
    finally:
        engine.dispose()
    return LabelSet(
        model=model,
        observations=[_observations(row, verify) for row in rows],
        returns=np.array([r.return_value for r in rows], np.float64),
        episode_ids=[r.episode_id for r in rows],
        sources=[r.source for r in rows],
        versions=np.array([r.model_version for r in rows], np.int64),
        created_at=np.array([r.created_at for r in rows], np.float64),
    )


def _observations(row: Row[Any], verify: bool) -> NDArray[np.float32]:
    """A row's trajectory (T, D), checked against its content digest when ``verify``."""
    blob = bytes(row.observations)
    try:
        x = decode_observations(blob, row.steps, row.obs_dim)
    except ValueError:
        raise LabelReadError(f"label {row.episode_id}: {len(blob)} bytes of observations") from None
    if verify and content_digest(row.model, row.source, row.return_value, x) != row.digest:
        raise LabelReadError(f"label {row.episode_id} fails its content digest")
    return x


def label_stats(url: str) -> list[dict[str, Any]]:
    """``[{model, source, labels, steps}]`` for the store at ``url``, sorted."""
    engine = _engine(url)
    try:
        if not _has_table(engine):
            return []
        query = select(
            LABELS.c.model,
            LABELS.c.source,
            func.count(),
            func.coalesce(func.sum(LABELS.c.steps), 0),
        ).group_by(LABELS.c.model, LABELS.c.source)
        with engine.connect() as conn:
            rows = conn.execute(query).all()
    except SQLAlchemyError as exc:
        raise LabelReadError(f"cannot read labels from {redact_url(url)}: {exc}") from None
    finally:
        engine.dispose()
    return [
        {"model": str(m), "source": str(s), "labels": int(n), "steps": int(t)}
        for m, s, n, t in sorted(rows, key=lambda r: (r[0], r[1]))
    ]


def task_label_stats(url: str) -> list[dict[str, Any]]:
    """Per task of the task form (``POST /v1/episodes``, ``POST /v1/labels`` with ``task``):
    ``[{task, episodes, labelled, unlabelled, steps, sources: {source: labels}}]``, sorted."""
    engine = _engine(url)
    try:
        tables = inspect(engine)
        if not (tables.has_table(EPISODES.name) and tables.has_table(RETURNS.name)):
            return []
        labelled = select(RETURNS.c.episode_id).distinct().subquery()
        episodes = (
            select(
                EPISODES.c.task,
                func.count(),
                func.coalesce(func.sum(EPISODES.c.steps), 0),
                func.count(labelled.c.episode_id),
            )
            .outerjoin(labelled, labelled.c.episode_id == EPISODES.c.episode_id)
            .group_by(EPISODES.c.task)
        )
        sources = select(RETURNS.c.task, RETURNS.c.source, func.count()).group_by(
            RETURNS.c.task, RETURNS.c.source
        )
        with engine.connect() as conn:
            per_task = conn.execute(episodes).all()
            per_source = conn.execute(sources).all()
    except SQLAlchemyError as exc:
        raise LabelReadError(f"cannot read labels from {redact_url(url)}: {exc}") from None
    finally:
        engine.dispose()
    by_source: dict[str, dict[str, int]] = {}
    for task, source, n in per_source:
        by_source.setdefault(str(task), {})[str(source)] = int(n)
    return [
        {
            "task": str(task),
            "episodes": int(n),
            "labelled": int(done),
            "unlabelled": int(n) - int(done),
            "steps": int(steps),
            "sources": dict(sorted(by_source.get(str(task), {}).items())),
        }
        for task, n, steps, done in sorted(per_task, key=lambda r: str(r[0]))
    ]


# -- exporting -------------------------------------------------------------------------------
def task_of(model: str) -> str:
    """``key-csc`` → ``key``; ``lunar_lander-emb`` → ``lunar_lander``; an ensemble's
    ``key-ens-csc`` → ``key`` (task names have no '-')."""
    task, sep, _ = model.partition("-")
    if not sep or not task:
        raise ValueError(f"{model!r} is not a model name <task>-<arch>")
    return task


def labels_to_dataset(
    labels: LabelSet, *, obs_names: Sequence[str] = (), store: str | None = None
) -> Dataset:
    """The labels as a :class:`~spectator.training.datasets.Dataset` (see the module docstring)."""
    n = len(labels)
    if n == 0:
        raise ValueError(f"no labels for {labels.model}: nothing to export")
    lengths = np.array([len(x) for x in labels.observations], np.int64)
    T, D = int(lengths.max()), labels.obs_dim
    observations = np.zeros((n, T, D), np.float32)
    rewards = np.zeros((n, T), np.float32)
    for i, x in enumerate(labels.observations):
        observations[i, : len(x)] = x
        rewards[i, len(x) - 1] = labels.returns[i]  # the return, credited to the last step
    metadata: dict[str, Any] = {
        "labels": True,
        "rewards_known": False,
        "rewards": "unknown: each bag's return is credited to its last step",
        "model": labels.model,
        "n_bags": n,
        "obs_names": list(obs_names),
        "hidden_names": [],
        "sources": labels.source_counts(),
        "model_versions": sorted({int(v) for v in labels.versions}),
        "first_label_at": float(labels.created_at.min()),
        "last_label_at": float(labels.created_at.max()),
        "exported_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "label_store": None if store is None else redact_url(store),
    }
    return Dataset(
        task=task_of(labels.model),
        observations=observations,
        rewards=rewards,
        hidden=np.zeros((n, T, 0), np.float32),
        returns=labels.returns.copy(),  # exact; the float32 rewards sum to it within 1e-7
        lengths=lengths,
        outcomes=np.full(n, -1, np.int64),
        metadata=metadata,
    )


def export_labels(
    url: str,
    model: str,
    out: Path,
    *,
    sources: Sequence[str] = (),
    obs_names: Sequence[str] = (),
) -> tuple[Path, LabelSet]:
    """Writes ``model``'s labels in the store at ``url`` to the dataset file ``out``."""
    labels = read_labels(url, model, sources=sources)
    dataset = labels_to_dataset(labels, obs_names=obs_names, store=url)
    return save_dataset(dataset, out), labels
