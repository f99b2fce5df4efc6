"""The label database shared by the service (which writes labels) and training (which reads them).

``spectator.service`` and ``spectator.training`` never import each other, so what both must
agree on about the database lives here, declared once:

- :mod:`spectator.labelstore.tables`: the tables (SQLAlchemy Core), all in one ``METADATA``;
  today ``LABELS``, the ``spectator_labels`` table.
- :mod:`spectator.labelstore.encoding`: a trajectory's bytes (float32, little-endian, row-major)
  and a label's content digest.
- :mod:`spectator.labelstore.engine`: engines from a URL (SQLite or PostgreSQL) for the writer
  and for readers, the default URL, and URL helpers.

It imports SQLAlchemy and numpy only. docs/guide/retraining.md describes the table and the loop
around it (labels in through the service, ``spectator retrain`` reading them back).
"""

from spectator.labelstore.encoding import content_digest, decode_observations, encode_observations
from spectator.labelstore.engine import (
    DEFAULT_URL,
    LabelDatabaseMissingError,
    make_engine,
    make_reader_engine,
    normalise_url,
    redact_url,
    sqlite_path,
)
from spectator.labelstore.tables import LABEL_TABLE, LABELS, METADATA

__all__ = [
    "DEFAULT_URL",
    "LABELS",
    "LABEL_TABLE",
    "METADATA",
    "LabelDatabaseMissingError",
    "content_digest",
    "decode_observations",
    "encode_observations",
    "make_engine",
    "make_reader_engine",
    "normalise_url",
    "redact_url",
    "sqlite_path",
]
