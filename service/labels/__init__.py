"""Return labels in: the durable label store behind ``POST /v1/labels``.

Holds:

- :class:`~spectator.service.labels.label_store.LabelStore`: idempotent inserts by ``episode_id``,
  lookups and per-model, per-source counts, in the label database of
  :mod:`spectator.labelstore` (its table, float32 encoding, content digest and engines for
  SQLite and PostgreSQL, shared with training, which reads the same database by URL).
- :class:`~spectator.service.labels.label_intake.LabelService`: the checks a label passes before it
  is stored (model, observation length and finiteness, trajectory length, return), and the
  labelling of recorded sessions.
- :mod:`spectator.service.labels.label_schemas`: the request and response bodies.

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
