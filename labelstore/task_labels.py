"""Reading a task's return-labelled trajectories, whichever way they were submitted.

A return label reaches the database in one of two forms: for a served model
(``POST /v1/labels {model, ...}``, a row of ``LABELS`` whose model is ``<task>-<arch>``), or
for a stored episode of a task (``EPISODES`` with its ``RETURNS`` row). Training from labels
wants both as one list: :func:`read_task_labels`. Each row is checked against its digest
(a row that does not match raises :class:`CorruptLabelError`: the database was edited or
damaged), and an ``episode_id`` in both forms counts once, as the episode's label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Engine, select

from spectator.labelstore.encoding import content_digest, decode_observations, episode_digest
from spectator.labelstore.tables import EPISODES, LABELS, RETURNS

__all__ = ["CorruptLabelError", "TaskLabel", "model_task", "read_task_labels"]


class CorruptLabelError(ValueError):
    """A stored row whose content does not match its digest."""


@dataclass(frozen=True)
class TaskLabel:
    """One return-labelled trajectory of a task."""

    episode_id: str
    observations: NDArray[np.float32]  # T,D
    return_value: float
    source: str


def model_task(model: str) -> str:
    """The task of a served model's name: ``key-csc`` → ``key``, and an ensemble's
    ``key-ens-csc`` → ``key`` (task names have no '-', so the task is the first part)."""
    return model.split("-", 1)[0]


def read_task_labels(engine: Engine, task: str) -> list[TaskLabel]:
    """Every return-labelled trajectory of ``task``, in the order they were stored.

    Labelled episodes first (``RETURNS`` joined to ``EPISODES``), then the model-form labels
    of the task's models whose ``episode_id`` is not an episode's. Tables an older database
    does not have yet read as empty.
    """
    labels: list[TaskLabel] = []
    with engine.connect() as conn:
        tables = set(engine.dialect.get_table_names(conn))
        if {EPISODES.name, RETURNS.name} <= tables:
            query = (
                select(EPISODES, RETURNS.c.return_value, RETURNS.c.source.label("label_source"))
                .join(RETURNS, RETURNS.c.episode_id == EPISODES.c.episode_id)
                .where(EPISODES.c.task == task)
                .order_by(RETURNS.c.id)
            )
            for row in conn.execute(query):
                x = decode_observations(row.observations, row.steps, row.obs_dim)
                if episode_digest(task, x) != row.digest:
                    raise CorruptLabelError(f"episode {row.episode_id!r} does not match its digest")
                labels.append(TaskLabel(row.episode_id, x, row.return_value, row.label_source))
        if LABELS.name in tables:
            seen = {label.episode_id for label in labels}
            query = select(LABELS).where(LABELS.c.model.like(f"{task}-%")).order_by(LABELS.c.id)
            for row in conn.execute(query):
                if model_task(row.model) != task or row.episode_id in seen:
                    continue
                x = decode_observations(row.observations, row.steps, row.obs_dim)
                if content_digest(row.model, row.source, row.return_value, x) != row.digest:
                    raise CorruptLabelError(f"label {row.episode_id!r} does not match its digest")
                labels.append(TaskLabel(row.episode_id, x, row.return_value, row.source))
    return labels
