"""Return labels in: the durable label store behind ``POST /v1/labels`` (DESIGN §4).

Holds:

- :mod:`spectator.service.labels.label_table`: the ``spectator_labels`` table, its float32 encoding
  and content digest, engines for SQLite (WAL, ``synchronous=FULL``) and PostgreSQL.
- :class:`~spectator.service.labels.label_store.LabelStore`: idempotent inserts by ``episode_id``,
  lookups and per-model, per-source counts.
- :class:`~spectator.service.labels.label_intake.LabelService`: the checks a label passes before it
  is stored (model, observation length and finiteness, trajectory length, return), and the
  labelling of recorded sessions.
- :mod:`spectator.service.labels.label_schemas`: the request and response bodies.

Training reads the same table by URL without importing this package
(``training/label_export.py``); docs/retraining.md describes the whole loop.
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
