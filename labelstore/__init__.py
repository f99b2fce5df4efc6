"""The label database shared by the service (which writes labels) and training (which reads them).

``spectator.service`` and ``spectator.training`` never import each other, so what both must
agree on about the database lives here, declared once:

- :mod:`spectator.labelstore.tables`: the tables (SQLAlchemy Core), all in one ``METADATA``:
  ``LABELS`` (labels for a served model), ``TASKS`` (user tasks), ``EPISODES`` (stored
  trajectories), ``RETURNS`` (their return labels), ``PREFERENCES`` (pairwise preferences
  between them), ``RATINGS`` (their ordinal ratings) and ``TASK_SCALES`` (a task's scale).
- :mod:`spectator.labelstore.encoding`: a trajectory's bytes (float32, little-endian,
  row-major), a label's and an episode's content digests.
- :mod:`spectator.labelstore.task_labels`: a task's labels of every kind, for training:
  :func:`read_task_labels` (returns, in either form), :func:`read_task_preferences`,
  :func:`read_task_ratings`, :func:`read_task_scale` and :func:`read_task_episodes` (the
  stored episodes' observations).
- :mod:`spectator.labelstore.engine`: engines from a URL (SQLite or PostgreSQL) for the writer
  and for readers, the default URL, and URL helpers.

It imports SQLAlchemy and numpy only. docs/guide/retraining.md describes the table and the loop
around it (labels in through the service, ``spectator retrain`` reading them back).
"""

from spectator.labelstore.encoding import (
    content_digest,
    decode_observations,
    encode_observations,
    episode_digest,
    preference_digest,
)
from spectator.labelstore.engine import (
    DEFAULT_URL,
    LabelDatabaseMissingError,
    create_schema,
    make_engine,
    make_reader_engine,
    normalise_url,
    redact_url,
    sqlite_path,
)
from spectator.labelstore.tables import (
    EPISODES,
    LABEL_TABLE,
    LABELS,
    METADATA,
    PREFERENCES,
    RATINGS,
    RETURNS,
    TASK_SCALES,
    TASKS,
)
from spectator.labelstore.task_labels import (
    DEFAULT_SCALE,
    CorruptLabelError,
    TaskLabel,
    TaskPreference,
    TaskRating,
    model_task,
    parse_scale,
    read_task_episodes,
    read_task_labels,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
)

__all__ = [
    "DEFAULT_SCALE",
    "DEFAULT_URL",
    "EPISODES",
    "LABELS",
    "LABEL_TABLE",
    "METADATA",
    "PREFERENCES",
    "RATINGS",
    "RETURNS",
    "TASKS",
    "TASK_SCALES",
    "CorruptLabelError",
    "LabelDatabaseMissingError",
    "TaskLabel",
    "TaskPreference",
    "TaskRating",
    "content_digest",
    "create_schema",
    "decode_observations",
    "encode_observations",
    "episode_digest",
    "make_engine",
    "make_reader_engine",
    "model_task",
    "normalise_url",
    "parse_scale",
    "preference_digest",
    "read_task_episodes",
    "read_task_labels",
    "read_task_preferences",
    "read_task_ratings",
    "read_task_scale",
    "redact_url",
    "sqlite_path",
]
