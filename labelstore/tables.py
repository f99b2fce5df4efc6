"""The label database's tables (SQLAlchemy Core), all in one :data:`METADATA`.

Holds :data:`LABELS` (``spectator_labels``, return labels submitted for a served model),
:data:`TASKS` (``spectator_tasks``, user tasks defined as data), :data:`EPISODES`
(``spectator_episodes``, stored trajectories of a task, labelled or not), :data:`RETURNS`
(``spectator_returns``, return labels of stored episodes), :data:`PREFERENCES`
(``spectator_preferences``, pairwise preferences between stored episodes), :data:`RATINGS`
(``spectator_ratings``, ordinal ratings of stored episodes) and :data:`TASK_SCALES`
(``spectator_task_scales``, the ordered rating scale of a task). ``METADATA.create_all`` creates
every table the database holds; the service calls it on first use (tables added later are
created then in an older database; existing tables are never altered).

One row of :data:`LABELS` is one labelled trajectory::

    id             integer primary key (insertion order)
    episode_id     unique: the idempotency key (a retry with the same id is stored once)
    model          <task>-<arch>; model_version: the version whose observation spec it passed
    source         who labelled it (oracle, rater, survey…), for stats and filtering
    return_value   the label (float64), in task units
    steps, obs_dim T and D
    observations   T·D float32, little-endian, row-major: 4·T·D bytes (encoding.py)
    digest         sha256 of (model, source, T, D, return, observations): a retry is the same
                   label exactly when its digest is; a reader can verify every row with it
    session_id     the recorded session it came from, if any
    created_at     unix seconds (float64)

Existing databases must keep opening: change a column, constraint or index only together with
a migration of the stored rows (tests/labelstore pins the schema).
"""

from __future__ import annotations

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    Column,
    Double,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)

__all__ = [
    "EPISODES",
    "LABELS",
    "LABEL_TABLE",
    "METADATA",
    "PREFERENCES",
    "RATINGS",
    "RETURNS",
    "TASKS",
    "TASK_SCALES",
]

#: Every table of the label database.
METADATA = MetaData()

LABEL_TABLE = "spectator_labels"

LABELS = Table(
    LABEL_TABLE,
    METADATA,
    # BIGINT on PostgreSQL; SQLite autoincrements only an INTEGER PRIMARY KEY (the rowid).
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("episode_id", String(128), nullable=False),
    Column("model", String(80), nullable=False),
    Column("model_version", Integer, nullable=False),
    Column("source", String(64), nullable=False),
    Column("return_value", Double, nullable=False),
    Column("steps", Integer, nullable=False),
    Column("obs_dim", Integer, nullable=False),
    Column("observations", LargeBinary, nullable=False),
    Column("digest", String(64), nullable=False),
    Column("session_id", String(64), nullable=True),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("episode_id", name="uq_spectator_labels_episode_id"),
    Index("ix_spectator_labels_model_source", "model", "source"),
)

#: One row per user task (built-in tasks are not stored: they are the library's)::
#:
#:     name         ^[a-z][a-z0-9_]{0,63}$, the first half of its models' names
#:     obs_dim      D, the length of one observation
#:     obs_names    JSON list of D names, or NULL
#:     description  free text, or NULL
#:     digest       sha256 of the spec (name, D, names, description): one spec per name
#:     created_at   unix seconds
TASKS = Table(
    "spectator_tasks",
    METADATA,
    Column("name", String(64), primary_key=True),
    Column("obs_dim", Integer, nullable=False),
    Column("obs_names", Text, nullable=True),
    Column("description", Text, nullable=True),
    Column("digest", String(64), nullable=False),
    Column("created_at", Double, nullable=False),
)

#: One row per stored trajectory of a task (built-in or user), labelled later or never::
#:
#:     id             integer primary key (insertion order)
#:     episode_id     unique: the idempotency key, and what labels refer to
#:     task           the task's name
#:     source         where it came from (a policy, a recorded session, an import)
#:     steps, obs_dim T and D
#:     observations   T·D float32 as in LABELS (encoding.py)
#:     digest         sha256 of (task, T, D, observations): episode_digest
#:     session_id     the recorded session it came from, if any
#:     created_at     unix seconds
EPISODES = Table(
    "spectator_episodes",
    METADATA,
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("episode_id", String(128), nullable=False),
    Column("task", String(64), nullable=False),
    Column("source", String(64), nullable=False),
    Column("steps", Integer, nullable=False),
    Column("obs_dim", Integer, nullable=False),
    Column("observations", LargeBinary, nullable=False),
    Column("digest", String(64), nullable=False),
    Column("session_id", String(64), nullable=True),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("episode_id", name="uq_spectator_episodes_episode_id"),
    Index("ix_spectator_episodes_task", "task"),
)

#: One return label per stored episode (a second, different one is a conflict)::
#:
#:     episode_id     the labelled episode (EPISODES.episode_id), unique
#:     task           the episode's task (denormalised, for counting and reading by task)
#:     return_value   the label (float64), in task units
#:     source         who labelled it
#:     created_at     unix seconds
RETURNS = Table(
    "spectator_returns",
    METADATA,
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("episode_id", String(128), nullable=False),
    Column("task", String(64), nullable=False),
    Column("return_value", Double, nullable=False),
    Column("source", String(64), nullable=False),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("episode_id", name="uq_spectator_returns_episode_id"),
    Index("ix_spectator_returns_task", "task"),
)

#: One row per pairwise preference between two stored episodes of a task::
#:
#:     id             integer primary key (insertion order)
#:     preference_id  unique: the idempotency key (a retry with the same id is stored once)
#:     task           the task of both episodes
#:     episode_a      EPISODES.episode_id of the first episode
#:     episode_b      EPISODES.episode_id of the second (never the first's)
#:     preferred      'a' (a ≻ b), 'b' (b ≻ a) or 'tie'
#:     source         who judged it
#:     digest         sha256 of (task, a, b, preferred, source): encoding.preference_digest; a
#:                    retry is the same preference exactly when its digest is
#:     created_at     unix seconds
PREFERENCES = Table(
    "spectator_preferences",
    METADATA,
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("preference_id", String(128), nullable=False),
    Column("task", String(64), nullable=False),
    Column("episode_a", String(128), nullable=False),
    Column("episode_b", String(128), nullable=False),
    Column("preferred", String(3), nullable=False),
    Column("source", String(64), nullable=False),
    Column("digest", String(64), nullable=False),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("preference_id", name="uq_spectator_preferences_preference_id"),
    CheckConstraint("preferred IN ('a', 'b', 'tie')", name="ck_spectator_preferences_preferred"),
    CheckConstraint("episode_a <> episode_b", name="ck_spectator_preferences_two_episodes"),
    Index("ix_spectator_preferences_task", "task"),
)

#: One ordinal rating per stored episode (a second, different one is a conflict, as for
#: RETURNS)::
#:
#:     episode_id     the rated episode (EPISODES.episode_id), unique
#:     task           the episode's task (denormalised, for counting and reading by task)
#:     rating         index into the task's scale (TASK_SCALES), 0 = worst
#:     source         who rated it
#:     created_at     unix seconds
RATINGS = Table(
    "spectator_ratings",
    METADATA,
    Column("id", BigInteger().with_variant(Integer, "sqlite"), primary_key=True),
    Column("episode_id", String(128), nullable=False),
    Column("task", String(64), nullable=False),
    Column("rating", Integer, nullable=False),
    Column("source", String(64), nullable=False),
    Column("created_at", Double, nullable=False),
    UniqueConstraint("episode_id", name="uq_spectator_ratings_episode_id"),
    CheckConstraint("rating >= 0", name="ck_spectator_ratings_rating"),
    Index("ix_spectator_ratings_task", "task"),
)

#: A task's rating scale, worst level first, set once (by ``PUT /v1/tasks/{name}/scale``,
#: or, as the default bad/neutral/good, by the task's first rating: the ratings' indices
#: mean what the scale says, so it never changes)::
#:
#:     task           the task's name (built-in or user)
#:     scale          JSON list of the level names, worst first
#:     created_at     unix seconds
TASK_SCALES = Table(
    "spectator_task_scales",
    METADATA,
    Column("task", String(64), primary_key=True),
    Column("scale", Text, nullable=False),
    Column("created_at", Double, nullable=False),
)
