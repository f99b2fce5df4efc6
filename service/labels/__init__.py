"""Return labels in: the durable label store behind ``POST /v1/labels``, tasks and episodes.

Holds:

- :class:`~spectator.service.labels.label_store.LabelStore`: idempotent inserts by ``episode_id``,
  lookups and per-model, per-source counts, in the label database of
  :mod:`spectator.labelstore` (its table, float32 encoding, content digest and engines for
  SQLite and PostgreSQL, shared with training, which reads the same database by URL).
- :class:`~spectator.service.labels.label_intake.LabelService`: the checks a label passes before it
  is stored (model, observation length and finiteness, trajectory length, return), and the
  labelling of recorded sessions.
- :mod:`spectator.service.labels.label_schemas`: the request and response bodies.
- :class:`~spectator.service.labels.task_store.TaskStore` and
  :class:`~spectator.service.labels.task_intake.TaskService`: user tasks (``/v1/tasks``)
  beside the built-in ones of ``spectator.tasks.registry``.
- :class:`~spectator.service.labels.episode_store.EpisodeStore` and
  :class:`~spectator.service.labels.episode_intake.EpisodeService`: stored episodes of a task
  and their return labels (``POST /v1/episodes``, the task and episode forms of
  ``POST /v1/labels``, batches), and the episodes recorded sessions become when they end.
- :class:`~spectator.service.labels.queries.QueryService` (with
  :mod:`~spectator.service.labels.query_store` and
  :mod:`~spectator.service.labels.query_select`): ``GET /v1/queries``, the stored episodes
  (or pairs) most worth labelling next, by an ensemble's disagreement, kept apart.

docs/guide/service.md describes the endpoints and docs/guide/retraining.md the whole loop.
"""

from spectator.service.labels.label_store import (
    LabelConflictError,
    LabelStore,
    LabelStoreError,
    LabelStoreUnavailableError,
    NewLabel,
    StoredLabel,
)

__all__ = [
    "LabelConflictError",
    "LabelStore",
    "LabelStoreError",
    "LabelStoreUnavailableError",
    "NewLabel",
    "StoredLabel",
]
