"""Episodes from a file into the label store, with their labels: ``spectator labels import``.

Holds :func:`read_label_file` (→ :class:`LabelFile`: :class:`FileEpisode` and
:class:`FilePreference` lists and a scale), :func:`read_episode_file` (its episodes),
:func:`import_episodes` (→ :class:`ImportResult`), :data:`FORMATS` and :class:`LabelImportError`.

Formats, by the file's suffix:

- ``.npz``: the project's dataset format (:mod:`spectator.training.datasets`, as
  ``spectator data generate`` and ``spectator labels export`` write it); every bag is an
  episode (its valid steps) and its ``returns`` entry its label. The dataset's task must be
  the one imported into.
- ``.jsonl`` (or ``.ndjson``): one JSON object per line (blank lines skipped), of three
  kinds (``kind``, ``episode`` when absent, so every file of the first format still imports):

  - an episode, ``{"observations": [[...], ...], "return": 3.0, "episode_id": "run7-ep42"}``:
    observations T × D numbers (T ≥ 1), ``return`` optional (absent or null: the episode is
    stored without a return, to be labelled later), ``episode_id`` optional (1 to 128
    characters); and, optional too, ``rating`` (a level of the task's scale, by name or
    index), ``source`` (the episode's, and its labels', instead of ``--source``),
    ``return_source`` and ``rating_source`` (a label's own source), ``kind: "episode"``;
  - a pairwise preference, ``{"kind": "preference", "a": "run7-ep42", "b": "run7-ep43",
    "preferred": "a", "preference_id": "p1", "source": "alice"}``: ``a`` and ``b`` episode
    ids of the file or of the task's stored episodes (never the same), ``preferred`` ``a``,
    ``b`` or ``tie``, ``preference_id`` optional (by default ``import-`` and 32 hex digits of
    its :func:`~spectator.labelstore.preference_digest`), ``source`` optional;
  - the task's rating scale, ``{"kind": "scale", "scale": ["bad", "neutral", "good"]}`` (worst
    first, 2 to 64 distinct names; at most one such line): the scale the file's ratings are
    on. A task's scale is set once: a stored one must be the same.

  ``spectator labels export --task`` writes this format.
- ``.parquet`` (or ``.pq``): the fields of the episode lines as columns (``observations`` a
  list of lists of numbers); needs pyarrow (``pip install pyarrow``).

An episode without an ``episode_id`` gets ``import-`` and the first 32 hex digits of its
:func:`~spectator.labelstore.episode_digest` (``-2``, ``-3``… for later copies of the same
trajectory in one file), so importing a file again stores nothing twice.

Everything is checked before anything is written (the task exists, built-in or in ``TASKS``;
every observation has the task's D and is finite in float32; every return is finite; every
rating is on the task's scale; every preference compares two episodes of the task), and the
file is written in one transaction: an error stores nothing. Rows go into ``EPISODES`` (source
``--source``, ``import`` by default), ``RETURNS``, ``RATINGS``, ``PREFERENCES`` and
``TASK_SCALES`` (ratings without a scale fix the default one, as the service does); an
``episode_id`` already stored with the same trajectory (and the same return and rating) is a
duplicate and is skipped, with another trajectory, task, return or rating it is an error, and
so is a ``preference_id`` stored with another preference.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Connection, Engine, insert, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    DEFAULT_SCALE,
    EPISODES,
    PREFERENCES,
    RATINGS,
    RETURNS,
    TASK_SCALES,
    LabelDatabaseMissingError,
    create_schema,
    encode_observations,
    episode_digest,
    make_engine,
    make_reader_engine,
    parse_scale,
    preference_digest,
    redact_url,
    sqlite_path,
)
from spectator.training.label_runs import LabelTask, LabelTrainingError, find_task

__all__ = [
    "FIELDS",
    "FORMATS",
    "PREFERENCE_FIELDS",
    "FileEpisode",
    "FilePreference",
    "ImportResult",
    "LabelFile",
    "LabelImportError",
    "import_episodes",
    "read_episode_file",
    "read_label_file",
]

#: The file suffixes read, by format.
FORMATS = {
    ".npz": "npz",
    ".jsonl": "jsonl",
    ".ndjson": "jsonl",
    ".parquet": "parquet",
    ".pq": "parquet",
}
#: The fields of an episode's JSONL line or parquet row.
FIELDS = (
    "observations",
    "return",
    "episode_id",
    "rating",
    "source",
    "return_source",
    "rating_source",
    "kind",
)
#: The fields of a preference's JSONL line.
PREFERENCE_FIELDS = ("kind", "a", "b", "preferred", "preference_id", "source")
_MAX_ID = 128
_MAX_NAME = 64
_MAX_LEVELS = 64
_CHUNK = 500


class LabelImportError(RuntimeError):
    """A file that cannot be imported (one line: where and why); nothing was stored."""


@dataclass(frozen=True)
class FileEpisode:
    """One episode read from a file: where it was, its observations, its labels if any, and
    the sources given for it (None: ``--source``)."""

    where: str  # "line 3", "bag 7", "row 2"
    observations: NDArray[np.float32]  # T,D
    return_value: float | None
    episode_id: str | None
    rating: str | int | None = None
    source: str | None = None
    return_source: str | None = None
    rating_source: str | None = None


@dataclass(frozen=True)
class FilePreference:
    """One pairwise preference read from a file (``a``, ``b``: episode ids)."""

    where: str
    a: str
    b: str
    preferred: str  # "a", "b" or "tie"
    preference_id: str | None
    source: str | None


@dataclass(frozen=True)
class LabelFile:
    """What a file holds: episodes (with their returns and ratings), preferences between
    episodes, and the scale its ratings are on (None: the task's)."""

    episodes: list[FileEpisode]
    preferences: list[FilePreference]
    scale: tuple[str, ...] | None = None


@dataclass(frozen=True)
class ImportResult:
    """What an import stored: episodes and return labels, new and already there."""

    task: str
    episodes: int
    new_episodes: int
    labels: int
    new_labels: int
    ratings: int = 0
    new_ratings: int = 0
    preferences: int = 0
    new_preferences: int = 0
    scale: tuple[str, ...] | None = None  # set by this import (None: unchanged)

    def describe(self) -> str:
        text = (
            f"{self.episodes} episodes of task {self.task!r} ({self.new_episodes} new, "
            f"{self.episodes - self.new_episodes} already stored), {self.labels} return labels "
            f"({self.new_labels} new, {self.labels - self.new_labels} already stored)"
        )
        if self.ratings:
            text += (
                f", {self.ratings} ratings ({self.new_ratings} new, "
                f"{self.ratings - self.new_ratings} already stored)"
            )
        if self.preferences:
            text += (
                f", {self.preferences} preferences ({self.new_preferences} new, "
                f"{self.preferences - self.new_preferences} already stored)"
            )
        if self.scale is not None:
            text += f"; the task's rating scale is now {', '.join(self.scale)} (worst first)"
        return text


# -- reading ---------------------------------------------------------------------------------
def _observations(value: Any, where: str) -> NDArray[np.float32]:
    """``value`` as a (T, D) float32 array: T >= 1 rows of D >= 1 numbers, finite in float32."""
    try:
        raw = np.asarray(value)
    except ValueError:  # ragged rows
        raw = np.asarray([], object)
    if raw.ndim != 2 or raw.dtype.kind not in "iuf" or 0 in raw.shape:
        raise LabelImportError(
            f"{where}: observations must be a non-empty list of rows of D numbers each"
        )
    with np.errstate(over="ignore"):
        x = raw.astype(np.float32)
    if not np.isfinite(x).all():
        step = int(np.argwhere(~np.isfinite(x))[0][0])
        raise LabelImportError(f"{where}: observation {step} is not finite in float32")
    return x


def _return(value: Any, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise LabelImportError(f"{where}: return must be a number or null, got {value!r}")
    if not math.isfinite(float(value)):
        raise LabelImportError(f"{where}: return {value!r} is not finite")
    return float(value)


def _episode_id(value: Any, where: str, name: str = "episode_id") -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= _MAX_ID:
        raise LabelImportError(f"{where}: {name} must be a string of 1 to {_MAX_ID} characters")
    return value


def _name(value: Any, where: str, name: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= _MAX_NAME:
        raise LabelImportError(f"{where}: {name} must be a string of 1 to {_MAX_NAME} characters")
    return value


def _rating(value: Any, where: str) -> str | int | None:
    if value is None:
        return None
    if isinstance(value, str) and 1 <= len(value) <= _MAX_NAME:
        return value
    if isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0:
        return int(value)
    raise LabelImportError(
        f"{where}: rating must be a level's name or its index (0 = worst), got {value!r}"
    )


def _unknown(item: dict[str, Any], fields: Sequence[str], where: str) -> None:
    unknown = sorted(set(item) - set(fields))
    if unknown:
        raise LabelImportError(
            f"{where}: unknown field {unknown[0]!r} (fields: {', '.join(fields)})"
        )


def _episode(item: dict[str, Any], where: str) -> FileEpisode:
    _unknown(item, FIELDS, where)
    if "observations" not in item:
        raise LabelImportError(f"{where}: no observations")
    return FileEpisode(
        where,
        _observations(item["observations"], where),
        _return(item.get("return"), where),
        _episode_id(item.get("episode_id"), where),
        _rating(item.get("rating"), where),
        _name(item.get("source"), where, "source"),
        _name(item.get("return_source"), where, "return_source"),
        _name(item.get("rating_source"), where, "rating_source"),
    )


def _preference(item: dict[str, Any], where: str) -> FilePreference:
    _unknown(item, PREFERENCE_FIELDS, where)
    for key in ("a", "b", "preferred"):
        if key not in item:
            raise LabelImportError(f"{where}: a preference needs {key}")
    a, b = _episode_id(item["a"], where, "a"), _episode_id(item["b"], where, "b")
    assert a is not None and b is not None
    if a == b:
        raise LabelImportError(f"{where}: a and b are the same episode, {a!r}")
    preferred = item["preferred"]
    if preferred not in ("a", "b", "tie"):
        raise LabelImportError(f"{where}: preferred must be 'a', 'b' or 'tie', got {preferred!r}")
    return FilePreference(
        where,
        a,
        b,
        preferred,
        _episode_id(item.get("preference_id"), where, "preference_id"),
        _name(item.get("source"), where, "source"),
    )


def _scale(item: dict[str, Any], where: str) -> tuple[str, ...]:
    _unknown(item, ("kind", "scale"), where)
    levels = item.get("scale")
    if (
        not isinstance(levels, list)
        or not 2 <= len(levels) <= _MAX_LEVELS
        or not all(isinstance(v, str) and 1 <= len(v) <= _MAX_NAME for v in levels)
        or len(set(levels)) != len(levels)
    ):
        raise LabelImportError(
            f"{where}: scale must be a list of 2 to {_MAX_LEVELS} distinct names of 1 to "
            f"{_MAX_NAME} characters, worst first"
        )
    return tuple(levels)


def _record(item: Any, where: str) -> FileEpisode | FilePreference | tuple[str, ...]:
    """One line or row: an episode, a preference, or a scale."""
    if not isinstance(item, dict):
        raise LabelImportError(f"{where}: expected a JSON object with {', '.join(FIELDS[:3])}")
    item = {k: v for k, v in item.items() if v is not None}  # null (parquet: empty) = absent
    kind = item.get("kind", "episode")
    if kind == "episode":
        return _episode(item, where)
    if kind == "preference":
        return _preference(item, where)
    if kind == "scale":
        return _scale(item, where)
    raise LabelImportError(
        f"{where}: unknown kind {kind!r} (kinds: episode, the default; preference; scale)"
    )


Record = FileEpisode | FilePreference | tuple[str, ...]


def _read_jsonl(path: Path) -> Iterator[Record]:
    with path.open(encoding="utf-8") as f:
        for number, line in enumerate(f, start=1):
            if not line.strip():
                continue
            where = f"{path.name} line {number}"
            try:
                item = json.loads(line)
            except json.JSONDecodeError as exc:
                raise LabelImportError(f"{where}: not JSON ({exc.msg})") from None
            yield _record(item, where)


def _read_parquet(path: Path) -> Iterator[Record]:
    try:
        import pyarrow.parquet as pq  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        raise LabelImportError(
            f"reading {path.name} needs pyarrow: pip install pyarrow (or import .jsonl or .npz)"
        ) from None
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow's own errors
        raise LabelImportError(f"cannot read {path.name} as parquet: {exc}") from None
    for number, item in enumerate(table.to_pylist()):
        yield _record(item, f"{path.name} row {number}")


def _read_npz(path: Path, task: str) -> Iterator[FileEpisode]:
    from spectator.training.datasets import DatasetError, load_dataset

    try:
        dataset = load_dataset(path)
    except DatasetError as exc:
        raise LabelImportError(str(exc)) from None
    if dataset.task != task:
        raise LabelImportError(f"{path} holds task {dataset.task!r}, not {task!r}")
    for i in range(len(dataset)):
        x, _ = dataset.bag(i)
        yield FileEpisode(
            f"{path.name} bag {i}",
            _observations(np.asarray(x, np.float32), f"{path.name} bag {i}"),
            _return(float(dataset.returns[i]), f"{path.name} bag {i}"),
            None,
        )


def read_label_file(path: Path, task: str) -> LabelFile:
    """What ``path`` holds (format by suffix: module docstring), checked line by line.

    Raises:
        LabelImportError: no such file, an unknown suffix, a line or row that is not valid,
            two scales, or no episodes and no preferences.
    """
    if not path.is_file():
        raise LabelImportError(f"no file at {path}")
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise LabelImportError(
            f"{path.name}: unknown format {path.suffix!r} (read: {', '.join(FORMATS)})"
        )
    records: list[Record]
    if kind == "npz":
        records = list(_read_npz(path, task))
    elif kind == "jsonl":
        records = list(_read_jsonl(path))
    else:
        records = list(_read_parquet(path))
    episodes = [r for r in records if isinstance(r, FileEpisode)]
    preferences = [r for r in records if isinstance(r, FilePreference)]
    scales = [r for r in records if isinstance(r, tuple)]
    if len(scales) > 1:
        raise LabelImportError(f"{path.name} holds {len(scales)} scales; a task has one")
    if not episodes and not preferences:
        raise LabelImportError(f"{path.name} holds no episodes")
    return LabelFile(episodes, preferences, scales[0] if scales else None)


def read_episode_file(path: Path, task: str) -> list[FileEpisode]:
    """The episodes in ``path`` (:func:`read_label_file`'s; its preferences and scale are
    read by that).

    Raises:
        LabelImportError: no such file, an unknown suffix, or an episode that is not valid.
    """
    found = read_label_file(path, task).episodes
    if not found:
        raise LabelImportError(f"{path.name} holds no episodes")
    return found


# -- writing ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Row:
    episode_id: str
    where: str
    observations: NDArray[np.float32]
    digest: str
    return_value: float | None
    rating: str | int | None
    source: str  # the episode's
    return_source: str
    rating_source: str


@dataclass(frozen=True)
class _Preference:
    preference_id: str
    where: str
    a: str
    b: str
    preferred: str
    source: str
    digest: str


def _rows(task: str, episodes: Sequence[FileEpisode], source: str = "import") -> list[_Row]:
    """Every episode with its id (given or made from its digest), digest and sources; the same
    id twice must be the same episode, with the same labels."""
    rows: dict[str, _Row] = {}
    copies: dict[str, int] = {}
    for episode in episodes:
        digest = episode_digest(task, episode.observations)
        episode_id = episode.episode_id
        if episode_id is None:
            copies[digest] = copies.get(digest, 0) + 1
            k = copies[digest]
            episode_id = f"import-{digest[:32]}" + ("" if k == 1 else f"-{k}")
        own = episode.source or source
        row = _Row(
            episode_id,
            episode.where,
            episode.observations,
            digest,
            episode.return_value,
            episode.rating,
            own,
            episode.return_source or own,
            episode.rating_source or own,
        )
        seen = rows.get(episode_id)
        if seen is None:
            rows[episode_id] = row
        elif (
            seen.digest != digest
            or seen.return_value != row.return_value
            or seen.rating != row.rating
        ):
            raise LabelImportError(
                f"{episode.where}: episode_id {episode_id!r} is also {seen.where}, with another "
                "trajectory, return or rating"
            )
    return list(rows.values())


def _preferences(
    task: str, preferences: Sequence[FilePreference], source: str
) -> list[_Preference]:
    """Every preference with its id (given or made from its digest); the same id twice must
    be the same preference."""
    found: dict[str, _Preference] = {}
    for p in preferences:
        own = p.source or source
        digest = preference_digest(task, p.a, p.b, p.preferred, own)
        preference_id = p.preference_id or f"import-{digest[:32]}"
        row = _Preference(preference_id, p.where, p.a, p.b, p.preferred, own, digest)
        seen = found.get(preference_id)
        if seen is None:
            found[preference_id] = row
        elif seen.digest != digest:
            raise LabelImportError(
                f"{p.where}: preference_id {preference_id!r} is also {seen.where}, with another "
                "preference"
            )
    return list(found.values())


def _chunks(items: Sequence[Any]) -> Iterable[Sequence[Any]]:
    for start in range(0, len(items), _CHUNK):
        yield items[start : start + _CHUNK]


def _by_id(
    conn: Connection, columns: Sequence[Any], key: Any, ids: Sequence[str]
) -> dict[str, Any]:
    """The rows of ``columns`` whose ``key`` is one of ``ids``, by it."""
    found: dict[str, Any] = {}
    for chunk in _chunks(sorted(set(ids))):
        for row in conn.execute(select(*columns).where(key.in_(list(chunk)))):
            found[getattr(row, key.name)] = row
    return found


def _level(rating: str | int, scale: tuple[str, ...]) -> int | None:
    if isinstance(rating, str):
        return scale.index(rating) if rating in scale else None
    return rating if rating < len(scale) else None


def _scale_to_use(
    conn: Connection, task: str, wanted: tuple[str, ...] | None, rows: Sequence[_Row]
) -> tuple[tuple[str, ...], tuple[str, ...] | None]:
    """The scale the ratings are on, and the one to store (None: nothing to store)."""
    text = conn.execute(
        select(TASK_SCALES.c.scale).where(TASK_SCALES.c.task == task)
    ).scalar_one_or_none()
    stored = None if text is None else parse_scale(text)
    if wanted is not None and stored is not None and wanted != stored:
        raise LabelImportError(
            f"the file's scale ({', '.join(wanted)}) is not the one of task {task!r}, which is "
            f"set to {', '.join(stored)} already (a scale never changes); nothing was imported"
        )
    if stored is not None:
        return stored, None
    if wanted is not None:
        return wanted, wanted
    rated = any(row.rating is not None for row in rows)
    return DEFAULT_SCALE, DEFAULT_SCALE if rated else None  # ratings fix the default


def _write(
    conn: Connection,
    task: str,
    rows: Sequence[_Row],
    preferences: Sequence[_Preference] = (),
    scale: tuple[str, ...] | None = None,
) -> ImportResult:
    ids = [row.episode_id for row in rows]
    stored_episodes = _by_id(
        conn,
        (EPISODES.c.episode_id, EPISODES.c.task, EPISODES.c.digest),
        EPISODES.c.episode_id,
        ids,
    )
    stored_returns = _by_id(
        conn, (RETURNS.c.episode_id, RETURNS.c.return_value), RETURNS.c.episode_id, ids
    )
    stored_ratings = _by_id(
        conn, (RATINGS.c.episode_id, RATINGS.c.rating), RATINGS.c.episode_id, ids
    )
    levels, new_scale = _scale_to_use(conn, task, scale, rows)
    new_episodes, new_returns, new_ratings = [], [], []
    now = time.time()
    for row in rows:
        old = stored_episodes.get(row.episode_id)
        if old is None:
            new_episodes.append(
                {
                    "episode_id": row.episode_id,
                    "task": task,
                    "source": row.source,
                    "steps": int(row.observations.shape[0]),
                    "obs_dim": int(row.observations.shape[1]),
                    "observations": encode_observations(row.observations),
                    "digest": row.digest,
                    "session_id": None,
                    "created_at": now,
                }
            )
        elif old.task != task or old.digest != row.digest:
            other = f"of task {old.task!r}" if old.task != task else "with another trajectory"
            raise LabelImportError(
                f"{row.where}: episode_id {row.episode_id!r} is stored already {other}; "
                "nothing was imported"
            )
        if row.return_value is not None:
            label = stored_returns.get(row.episode_id)
            if label is None:
                new_returns.append(
                    {
                        "episode_id": row.episode_id,
                        "task": task,
                        "return_value": row.return_value,
                        "source": row.return_source,
                        "created_at": now,
                    }
                )
            elif label.return_value != row.return_value:
                raise LabelImportError(
                    f"{row.where}: episode {row.episode_id!r} is labelled {label.return_value!r}"
                    f" already, not {row.return_value!r}; nothing was imported"
                )
        if row.rating is not None:
            index = _level(row.rating, levels)
            if index is None:
                raise LabelImportError(
                    f"{row.where}: rating {row.rating!r} is not on task {task!r}'s scale "
                    f"({', '.join(f'{i} {v}' for i, v in enumerate(levels))}, worst first); "
                    "nothing was imported"
                )
            rated = stored_ratings.get(row.episode_id)
            if rated is None:
                new_ratings.append(
                    {
                        "episode_id": row.episode_id,
                        "task": task,
                        "rating": index,
                        "source": row.rating_source,
                        "created_at": now,
                    }
                )
            elif int(rated.rating) != index:
                level = levels[int(rated.rating)] if rated.rating < len(levels) else rated.rating
                raise LabelImportError(
                    f"{row.where}: episode {row.episode_id!r} is rated {level!r} already, not "
                    f"{levels[index]!r}; nothing was imported"
                )
    new_preferences = _new_preferences(conn, task, rows, preferences, now)
    if new_scale is not None:
        conn.execute(
            insert(TASK_SCALES).values(
                task=task,
                scale=json.dumps(list(new_scale), ensure_ascii=False, separators=(",", ":")),
                created_at=now,
            )
        )
    if new_episodes:
        conn.execute(insert(EPISODES), new_episodes)
    if new_returns:
        conn.execute(insert(RETURNS), new_returns)
    if new_ratings:
        conn.execute(insert(RATINGS), new_ratings)
    if new_preferences:
        conn.execute(insert(PREFERENCES), new_preferences)
    return ImportResult(
        task=task,
        episodes=len(rows),
        new_episodes=len(new_episodes),
        labels=sum(row.return_value is not None for row in rows),
        new_labels=len(new_returns),
        ratings=sum(row.rating is not None for row in rows),
        new_ratings=len(new_ratings),
        preferences=len(preferences),
        new_preferences=len(new_preferences),
        scale=new_scale,
    )


def _new_preferences(
    conn: Connection,
    task: str,
    rows: Sequence[_Row],
    preferences: Sequence[_Preference],
    now: float,
) -> list[dict[str, Any]]:
    """The preferences to insert: each between two episodes of the task (of the file or
    stored), new or the same as the stored one of its id."""
    if not preferences:
        return []
    in_file = {row.episode_id for row in rows}
    elsewhere = [e for p in preferences for e in (p.a, p.b) if e not in in_file]
    stored = _by_id(
        conn, (EPISODES.c.episode_id, EPISODES.c.task), EPISODES.c.episode_id, elsewhere
    )
    known = _by_id(
        conn,
        (PREFERENCES.c.preference_id, PREFERENCES.c.digest),
        PREFERENCES.c.preference_id,
        [p.preference_id for p in preferences],
    )
    new = []
    for p in preferences:
        for name, episode_id in (("a", p.a), ("b", p.b)):
            if episode_id in in_file:
                continue
            found = stored.get(episode_id)
            if found is None:
                raise LabelImportError(
                    f"{p.where}: {name} {episode_id!r} is neither an episode of the file nor a "
                    f"stored episode; nothing was imported"
                )
            if found.task != task:
                raise LabelImportError(
                    f"{p.where}: {name} {episode_id!r} is an episode of task {found.task!r}, "
                    f"not {task!r}; nothing was imported"
                )
        old = known.get(p.preference_id)
        if old is not None:
            if old.digest != p.digest:
                raise LabelImportError(
                    f"{p.where}: preference_id {p.preference_id!r} is stored already with "
                    "another preference; nothing was imported"
                )
            continue
        new.append(
            {
                "preference_id": p.preference_id,
                "task": task,
                "episode_a": p.a,
                "episode_b": p.b,
                "preferred": p.preferred,
                "source": p.source,
                "digest": p.digest,
                "created_at": now,
            }
        )
    return new


def _task(url: str, name: str) -> LabelTask:
    """The task imported into: built-in, or a ``TASKS`` row of the store at ``url``."""
    engine: Engine | None
    try:
        engine = make_reader_engine(url)
    except LabelDatabaseMissingError:
        engine = None
    try:
        task = find_task(engine, name)
    except SQLAlchemyError as exc:
        first = str(exc).strip().splitlines()[0]
        raise LabelImportError(f"cannot read {redact_url(url)}: {first}") from None
    except LabelTrainingError:
        where = "" if engine is not None else " (there is no database there yet)"
        raise LabelImportError(
            f"unknown task {name!r}: it is neither built-in nor defined in "
            f"{redact_url(url)}{where}: create it first (POST /v1/tasks)"
        ) from None
    finally:
        if engine is not None:
            engine.dispose()
    return task


def import_episodes(
    url: str,
    task: str,
    episodes: Sequence[FileEpisode],
    *,
    source: str = "import",
    preferences: Sequence[FilePreference] = (),
    scale: tuple[str, ...] | None = None,
) -> ImportResult:
    """Stores ``episodes`` of ``task`` (and their returns and ratings), ``preferences``
    between them (or stored episodes of the task) and ``scale`` (the scale the ratings are
    on) in the label store at ``url``, in one transaction (module docstring); ``source`` is
    what a file does not give.

    Raises:
        LabelImportError: an unknown task, an episode of another D, a rating off the scale, a
            preference between unknown episodes, a conflict with what is stored, or a store
            that cannot be written; nothing is stored then.
    """
    if not 1 <= len(source) <= 64:
        raise LabelImportError(f"--source must have 1 to 64 characters, got {source!r}")
    found = _task(url, task)
    for episode in episodes:
        if episode.observations.shape[1] != found.obs_dim:
            raise LabelImportError(
                f"{episode.where}: observes {episode.observations.shape[1]} features; task "
                f"{task!r} observes {found.obs_dim} ({', '.join(found.obs_names)}); nothing "
                "was imported"
            )
    rows = _rows(task, episodes, source)
    chosen = _preferences(task, preferences, source)
    folder = sqlite_path(url)
    if folder is not None:
        folder.parent.mkdir(parents=True, exist_ok=True)
    engine = make_engine(url)
    try:
        create_schema(engine)  # safe beside a server creating the same tables
        with engine.begin() as conn:
            return _write(conn, task, rows, chosen, scale)
    except SQLAlchemyError as exc:
        first = str(exc).strip().splitlines()[0]
        raise LabelImportError(
            f"cannot write to {redact_url(url)}: {first}; nothing was imported"
        ) from None
    finally:
        engine.dispose()
