"""Episodes from a file into the label store, with their return labels: ``spectator labels import``.

Holds :func:`read_episode_file` (→ :class:`FileEpisode` list), :func:`import_episodes`
(→ :class:`ImportResult`), :data:`FORMATS` and :class:`LabelImportError`.

Formats, by the file's suffix:

- ``.npz``: the project's dataset format (:mod:`spectator.training.datasets`, as
  ``spectator data generate`` and ``spectator labels export`` write it); every bag is an
  episode (its valid steps) and its ``returns`` entry its label. The dataset's task must be
  the one imported into.
- ``.jsonl`` (or ``.ndjson``): one JSON object per line (blank lines skipped),
  ``{"observations": [[...], ...], "return": 3.0, "episode_id": "run7-ep42"}``: observations
  T × D numbers (T ≥ 1), ``return`` optional (absent or null: the episode is stored
  unlabelled, to be labelled later), ``episode_id`` optional (1 to 128 characters); no other
  fields.
- ``.parquet`` (or ``.pq``): the same fields as columns (``observations`` a list of lists of
  numbers); needs pyarrow (``pip install pyarrow``).

An episode without an ``episode_id`` gets ``import-`` and the first 32 hex digits of its
:func:`~spectator.labelstore.episode_digest` (``-2``, ``-3``… for later copies of the same
trajectory in one file), so importing a file again stores nothing twice.

Everything is checked before anything is written (the task exists, built-in or in ``TASKS``;
every observation has the task's D and is finite in float32; every return is finite), and the
file is written in one transaction: an error stores nothing. Rows go into ``EPISODES`` (source
``--source``, ``import`` by default) and ``RETURNS``; an ``episode_id`` already stored with the
same trajectory (and the same return) is a duplicate and is skipped, with another trajectory,
task or return it is an error.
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
    EPISODES,
    RETURNS,
    LabelDatabaseMissingError,
    create_schema,
    encode_observations,
    episode_digest,
    make_engine,
    make_reader_engine,
    redact_url,
    sqlite_path,
)
from spectator.training.label_runs import LabelTask, LabelTrainingError, find_task

__all__ = [
    "FIELDS",
    "FORMATS",
    "FileEpisode",
    "ImportResult",
    "LabelImportError",
    "import_episodes",
    "read_episode_file",
]

#: The file suffixes read, by format.
FORMATS = {
    ".npz": "npz",
    ".jsonl": "jsonl",
    ".ndjson": "jsonl",
    ".parquet": "parquet",
    ".pq": "parquet",
}
#: The fields of a JSONL line or a parquet row.
FIELDS = ("observations", "return", "episode_id")
_MAX_ID = 128
_CHUNK = 500


class LabelImportError(RuntimeError):
    """A file that cannot be imported (one line: where and why); nothing was stored."""


@dataclass(frozen=True)
class FileEpisode:
    """One episode read from a file: where it was, its observations, its return if any."""

    where: str  # "line 3", "bag 7", "row 2"
    observations: NDArray[np.float32]  # T,D
    return_value: float | None
    episode_id: str | None


@dataclass(frozen=True)
class ImportResult:
    """What an import stored: episodes and return labels, new and already there."""

    task: str
    episodes: int
    new_episodes: int
    labels: int
    new_labels: int

    def describe(self) -> str:
        return (
            f"{self.episodes} episodes of task {self.task!r} ({self.new_episodes} new, "
            f"{self.episodes - self.new_episodes} already stored), {self.labels} return labels "
            f"({self.new_labels} new, {self.labels - self.new_labels} already stored)"
        )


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


def _episode_id(value: Any, where: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= _MAX_ID:
        raise LabelImportError(f"{where}: episode_id must be a string of 1 to {_MAX_ID} characters")
    return value


def _record(item: Any, where: str) -> FileEpisode:
    if not isinstance(item, dict):
        raise LabelImportError(f"{where}: expected a JSON object with {', '.join(FIELDS)}")
    unknown = sorted(set(item) - set(FIELDS))
    if unknown:
        raise LabelImportError(
            f"{where}: unknown field {unknown[0]!r} (fields: {', '.join(FIELDS)})"
        )
    if "observations" not in item:
        raise LabelImportError(f"{where}: no observations")
    return FileEpisode(
        where,
        _observations(item["observations"], where),
        _return(item.get("return"), where),
        _episode_id(item.get("episode_id"), where),
    )


def _read_jsonl(path: Path) -> Iterator[FileEpisode]:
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


def _read_parquet(path: Path) -> Iterator[FileEpisode]:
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


def read_episode_file(path: Path, task: str) -> list[FileEpisode]:
    """The episodes in ``path`` (format by suffix: module docstring), checked one by one.

    Raises:
        LabelImportError: no such file, an unknown suffix, or an episode that is not valid.
    """
    if not path.is_file():
        raise LabelImportError(f"no file at {path}")
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise LabelImportError(
            f"{path.name}: unknown format {path.suffix!r} (read: {', '.join(FORMATS)})"
        )
    if kind == "npz":
        episodes = list(_read_npz(path, task))
    elif kind == "jsonl":
        episodes = list(_read_jsonl(path))
    else:
        episodes = list(_read_parquet(path))
    if not episodes:
        raise LabelImportError(f"{path.name} holds no episodes")
    return episodes


# -- writing ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Row:
    episode_id: str
    where: str
    observations: NDArray[np.float32]
    digest: str
    return_value: float | None


def _rows(task: str, episodes: Sequence[FileEpisode]) -> list[_Row]:
    """Every episode with its id (given or made from its digest) and digest; the same id twice
    must be the same episode."""
    rows: dict[str, _Row] = {}
    copies: dict[str, int] = {}
    for episode in episodes:
        digest = episode_digest(task, episode.observations)
        episode_id = episode.episode_id
        if episode_id is None:
            copies[digest] = copies.get(digest, 0) + 1
            k = copies[digest]
            episode_id = f"import-{digest[:32]}" + ("" if k == 1 else f"-{k}")
        row = _Row(episode_id, episode.where, episode.observations, digest, episode.return_value)
        seen = rows.get(episode_id)
        if seen is None:
            rows[episode_id] = row
        elif seen.digest != digest or seen.return_value != row.return_value:
            raise LabelImportError(
                f"{episode.where}: episode_id {episode_id!r} is also {seen.where}, with another "
                "trajectory or return"
            )
    return list(rows.values())


def _chunks(items: Sequence[_Row]) -> Iterable[Sequence[_Row]]:
    for start in range(0, len(items), _CHUNK):
        yield items[start : start + _CHUNK]


def _stored(conn: Connection, rows: Sequence[_Row]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The stored episodes and returns of ``rows``' ids."""
    episodes: dict[str, Any] = {}
    returns: dict[str, Any] = {}
    for chunk in _chunks(rows):
        ids = [row.episode_id for row in chunk]
        stored = select(EPISODES.c.episode_id, EPISODES.c.task, EPISODES.c.digest)
        for row in conn.execute(stored.where(EPISODES.c.episode_id.in_(ids))):
            episodes[row.episode_id] = row
        labelled = select(RETURNS.c.episode_id, RETURNS.c.return_value)
        for label in conn.execute(labelled.where(RETURNS.c.episode_id.in_(ids))):
            returns[label.episode_id] = label
    return episodes, returns


def _write(conn: Connection, task: str, rows: Sequence[_Row], source: str) -> ImportResult:
    stored_episodes, stored_returns = _stored(conn, rows)
    new_episodes, new_returns = [], []
    now = time.time()
    for row in rows:
        old = stored_episodes.get(row.episode_id)
        if old is None:
            new_episodes.append(
                {
                    "episode_id": row.episode_id,
                    "task": task,
                    "source": source,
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
        if row.return_value is None:
            continue
        label = stored_returns.get(row.episode_id)
        if label is None:
            new_returns.append(
                {
                    "episode_id": row.episode_id,
                    "task": task,
                    "return_value": row.return_value,
                    "source": source,
                    "created_at": now,
                }
            )
        elif label.return_value != row.return_value:
            raise LabelImportError(
                f"{row.where}: episode {row.episode_id!r} is labelled {label.return_value!r} "
                f"already, not {row.return_value!r}; nothing was imported"
            )
    if new_episodes:
        conn.execute(insert(EPISODES), new_episodes)
    if new_returns:
        conn.execute(insert(RETURNS), new_returns)
    return ImportResult(
        task=task,
        episodes=len(rows),
        new_episodes=len(new_episodes),
        labels=sum(row.return_value is not None for row in rows),
        new_labels=len(new_returns),
    )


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
    url: str, task: str, episodes: Sequence[FileEpisode], *, source: str = "import"
) -> ImportResult:
    """Stores ``episodes`` of ``task`` (and their returns) in the label store at ``url``, in
    one transaction (module docstring).

    Raises:
        LabelImportError: an unknown task, an episode of another D, a conflict with what is
            stored, or a store that cannot be written; nothing is stored then.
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
    rows = _rows(task, episodes)
    folder = sqlite_path(url)
    if folder is not None:
        folder.parent.mkdir(parents=True, exist_ok=True)
    engine = make_engine(url)
    try:
        create_schema(engine)  # safe beside a server creating the same tables
        with engine.begin() as conn:
            return _write(conn, task, rows, source)
    except SQLAlchemyError as exc:
        first = str(exc).strip().splitlines()[0]
        raise LabelImportError(
            f"cannot write to {redact_url(url)}: {first}; nothing was imported"
        ) from None
    finally:
        engine.dispose()
