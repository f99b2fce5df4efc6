"""Labels out of the label store: reading them by URL, counting them, exporting a dataset.

Holds :func:`label_store_url`, :func:`read_labels` (→ :class:`LabelSet`), :func:`label_stats`,
:func:`task_label_stats`, :func:`labels_to_dataset`, :func:`export_labels`,
:func:`export_task_labels` (→ :class:`TaskExport`), :func:`task_of` and :class:`LabelReadError`.

The service writes labels; training reads them with SQLAlchemy directly, by URL, since neither
package imports the other. Both use the one declaration of the database in
:mod:`spectator.labelstore` (the table, the float32 encoding, the content digest, the engines);
docs/guide/retraining.md describes the table.

A dataset exported from labels has the format of :mod:`spectator.training.datasets` with two
conventions, recorded in its metadata (``"labels": true``, ``"rewards_known": false``):
per-step rewards are unknown, so each bag's return is credited to its last step (which keeps
``returns == rewards.sum(1)``, as :func:`~spectator.training.datasets.load_dataset` checks:
never use those rewards as ground truth), the oracle's hidden state is absent (H = 0), and the
outcome class is ``-1`` (unknown). That dataset holds return labels only; a task's labels of
every kind (returns, ratings, preferences, its scale) are exported as JSONL by
:func:`export_task_labels`, in the format ``spectator labels import`` reads
(:mod:`spectator.training.label_import`), so an export imports into another store as it was.
"""

from __future__ import annotations

import json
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
    DEFAULT_SCALE,
    DEFAULT_URL,
    EPISODES,
    LABEL_TABLE,
    LABELS,
    PREFERENCES,
    RATINGS,
    RETURNS,
    TASK_SCALES,
    CorruptLabelError,
    LabelDatabaseMissingError,
    content_digest,
    decode_observations,
    episode_digest,
    make_reader_engine,
    parse_scale,
    read_task_labels,
    read_task_preferences,
    redact_url,
)
from spectator.training.datasets import Dataset, save_dataset

__all__ = [
    "LabelReadError",
    "LabelSet",
    "TaskExport",
    "export_labels",
    "export_task_labels",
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
    """Per task of the task form (``POST /v1/episodes``, ``POST /v1/labels`` with ``task``,
    ``POST /v1/preferences``, ``POST /v1/ratings``): ``[{task, episodes, labelled,
    unlabelled, steps, sources: {source: return labels}, preferences, preference_sources,
    ratings, rating_sources, scale, rating_levels: {level: ratings}}]``, sorted by task.
    ``labelled`` counts the episodes with a return; ``scale`` is the task's rating scale
    (the default while none is stored), ``rating_levels`` in its order."""
    engine = _engine(url)
    try:
        tables = inspect(engine)
        if not (tables.has_table(EPISODES.name) and tables.has_table(RETURNS.name)):
            return []
        newer = {t.name for t in (PREFERENCES, RATINGS, TASK_SCALES) if tables.has_table(t.name)}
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
        preferences = select(PREFERENCES.c.task, PREFERENCES.c.source, func.count()).group_by(
            PREFERENCES.c.task, PREFERENCES.c.source
        )
        ratings = select(RATINGS.c.task, RATINGS.c.source, RATINGS.c.rating, func.count()).group_by(
            RATINGS.c.task, RATINGS.c.source, RATINGS.c.rating
        )
        with engine.connect() as conn:
            per_task = conn.execute(episodes).all()
            per_source = conn.execute(sources).all()
            per_judge = conn.execute(preferences).all() if PREFERENCES.name in newer else []
            per_rating = conn.execute(ratings).all() if RATINGS.name in newer else []
            scales = (
                dict(conn.execute(select(TASK_SCALES.c.task, TASK_SCALES.c.scale)).all())
                if TASK_SCALES.name in newer
                else {}
            )
    except SQLAlchemyError as exc:
        raise LabelReadError(f"cannot read labels from {redact_url(url)}: {exc}") from None
    finally:
        engine.dispose()
    by_source: dict[str, dict[str, int]] = {}
    for task, source, n in per_source:
        by_source.setdefault(str(task), {})[str(source)] = int(n)
    judges: dict[str, dict[str, int]] = {}
    for task, source, n in per_judge:
        judges.setdefault(str(task), {})[str(source)] = int(n)
    raters: dict[str, dict[str, int]] = {}
    levels: dict[str, dict[int, int]] = {}
    for task, source, level, n in per_rating:
        mine = raters.setdefault(str(task), {})
        mine[str(source)] = mine.get(str(source), 0) + int(n)
        counted = levels.setdefault(str(task), {})
        counted[int(level)] = counted.get(int(level), 0) + int(n)
    out = []
    for task, n, steps, done in sorted(per_task, key=lambda r: str(r[0])):
        name = str(task)
        scale = parse_scale(scales[name]) if name in scales else DEFAULT_SCALE
        counted = levels.get(name, {})
        out.append(
            {
                "task": name,
                "episodes": int(n),
                "labelled": int(done),
                "unlabelled": int(n) - int(done),
                "steps": int(steps),
                "sources": dict(sorted(by_source.get(name, {}).items())),
                "preferences": sum(judges.get(name, {}).values()),
                "preference_sources": dict(sorted(judges.get(name, {}).items())),
                "ratings": sum(counted.values()),
                "rating_sources": dict(sorted(raters.get(name, {}).items())),
                "scale": list(scale),
                "rating_levels": {v: counted.get(i, 0) for i, v in enumerate(scale)},
            }
        )
    return out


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


# -- a task's labels of every kind, as JSONL -------------------------------------------------
@dataclass(frozen=True)
class TaskExport:
    """What :func:`export_task_labels` wrote."""

    task: str
    episodes: int
    returns: int
    ratings: int
    preferences: int
    scale: tuple[str, ...] | None  # the stored scale, written as the file's first line

    def describe(self) -> str:
        scale = f", scale {', '.join(self.scale)}" if self.scale is not None else ""
        return (
            f"{self.episodes} episodes of task {self.task!r} with {self.returns} return labels, "
            f"{self.ratings} ratings and {self.preferences} preferences{scale}"
        )


def _task_lines(
    engine: Engine, task: str, sources: Sequence[str]
) -> tuple[list[dict[str, Any]], TaskExport]:
    """The JSONL lines of ``task``'s labels (module docstring of label_import)."""
    wanted = set(sources)

    def keep(source: str) -> bool:
        return not wanted or source in wanted

    with engine.connect() as conn:
        names = set(inspect(conn).get_table_names())
        if EPISODES.name not in names:
            episode_rows: list[Any] = []
        else:
            episode_rows = list(
                conn.execute(
                    select(EPISODES).where(EPISODES.c.task == task).order_by(EPISODES.c.id)
                )
            )
        returns = {}
        if RETURNS.name in names:
            for r in conn.execute(select(RETURNS).where(RETURNS.c.task == task)):
                returns[r.episode_id] = r
        ratings = {}
        if RATINGS.name in names:
            for r in conn.execute(select(RATINGS).where(RATINGS.c.task == task)):
                ratings[r.episode_id] = r
        text = None
        if TASK_SCALES.name in names:
            text = conn.execute(
                select(TASK_SCALES.c.scale).where(TASK_SCALES.c.task == task)
            ).scalar_one_or_none()
    scale = None if text is None else parse_scale(text)
    levels = scale if scale is not None else DEFAULT_SCALE
    lines: list[dict[str, Any]] = []
    if scale is not None:
        lines.append({"kind": "scale", "scale": list(scale)})
    n_returns = n_ratings = 0
    stored_ids = set()
    for row in episode_rows:
        x = decode_observations(bytes(row.observations), row.steps, row.obs_dim)
        if episode_digest(task, x) != row.digest:
            raise LabelReadError(f"episode {row.episode_id} fails its content digest")
        stored_ids.add(row.episode_id)
        line: dict[str, Any] = {
            "episode_id": row.episode_id,
            "observations": x.tolist(),
            "source": row.source,
        }
        ret = returns.get(row.episode_id)
        if ret is not None and keep(ret.source):
            line["return"] = float(ret.return_value)
            if ret.source != row.source:
                line["return_source"] = ret.source
            n_returns += 1
        rated = ratings.get(row.episode_id)
        if rated is not None and keep(rated.source):
            index = int(rated.rating)
            line["rating"] = levels[index] if index < len(levels) else index
            if rated.source != row.source:
                line["rating_source"] = rated.source
            n_ratings += 1
        lines.append(line)
    n_episodes = len(episode_rows)
    # Model-form labels of the task's models that are no stored episode's: as episodes with
    # their return (read_task_labels reads both forms, each episode once).
    for label in read_task_labels(engine, task):
        if label.episode_id in stored_ids or not keep(label.source):
            continue
        lines.append(
            {
                "episode_id": label.episode_id,
                "observations": label.observations.tolist(),
                "source": label.source,
                "return": float(label.return_value),
            }
        )
        n_episodes += 1
        n_returns += 1
    n_preferences = 0
    for p in read_task_preferences(engine, task):
        if not keep(p.source):
            continue
        lines.append(
            {
                "kind": "preference",
                "preference_id": p.preference_id,
                "a": p.a,
                "b": p.b,
                "preferred": p.preferred,
                "source": p.source,
            }
        )
        n_preferences += 1
    return lines, TaskExport(task, n_episodes, n_returns, n_ratings, n_preferences, scale)


def export_task_labels(
    url: str, task: str, out: Path, *, sources: Sequence[str] = ()
) -> tuple[Path, TaskExport]:
    """Writes ``task``'s stored episodes and labels of every kind in the store at ``url`` to
    the JSONL file ``out`` (``spectator labels import`` reads it back): the stored scale
    first, then every stored episode (with its return and rating, if any), then the
    model-form labels of the task's models as episodes with their return, then the
    preferences. ``sources``: only labels from these (every episode is written).

    Raises:
        LabelReadError: the store cannot be read, a row fails its digest, or the task has
            nothing stored.
    """
    engine = _engine(url)
    try:
        lines, summary = _task_lines(engine, task, sources)
    except SQLAlchemyError as exc:
        raise LabelReadError(f"cannot read labels from {redact_url(url)}: {exc}") from None
    except CorruptLabelError as exc:
        raise LabelReadError(str(exc)) from None
    finally:
        engine.dispose()
    if summary.episodes == 0:
        raise LabelReadError(f"task {task!r} has no stored episodes or labels in {redact_url(url)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    with partial.open("w", encoding="utf-8") as f:
        for line in lines:
            f.write(json.dumps(line, ensure_ascii=False, separators=(",", ":")) + "\n")
    partial.replace(out)
    return out, summary
