"""The online loops a server shows (``spectator serve --loop DIR``, ``SPECTATOR_LOOPS``):
:class:`LoopFolders`, read for ``GET /v1/loops`` and ``GET /v1/loops/{name}`` (the page's
loop view).

A loop (``spectator loop``, docs/guide/loop.md) writes three files into its folder as it
runs: ``status.jsonl`` (one event per line: ``start``, ``labels``, ``retrain``,
``version``, ``relabel``, ``done`` …), ``episodes.jsonl`` (one finished episode per line)
and ``state.json`` (its resumable state, replaced atomically). They are read here while the
loop writes them, and never written:

- a line without its newline yet (the loop is writing it) is read once it is complete; a
  line that is not a JSON object (a crash mid-write) is skipped;
- a missing file is an empty series; a folder without any is a loop not started yet;
- the two ``.jsonl`` files only grow, so each is read on from where the last read stopped
  (one that shrank or was replaced is read again from its start): a page polling a long
  loop costs the server the new lines only.

A loop's name is its ``loop_id`` (``state.json``, else the start event's configuration),
else its folder's name, made unique. The server never imports the loop's package
(``spectator.training.online`` loads Stable-Baselines3): these files are the interface.
"""

from __future__ import annotations

import json
import math
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
import orjson

from spectator.service.offload import pace

__all__ = ["MAX_POINTS", "MEAN_OVER", "JsonLines", "LoopFolder", "LoopFolders"]

#: The most points one series of ``GET /v1/loops/{name}`` has: longer ones are sampled.
MAX_POINTS = 2000
#: Episodes in the moving mean of the returns.
MEAN_OVER = 10

T = TypeVar("T")
Record = dict[str, Any]
#: One episode as kept: (env_steps, env_return, served_return, version), NaN where missing
#: (so that a whole series becomes one float array at once).
EpisodePoint = tuple[float, float, float, float]

_NAME_JUNK = re.compile(r"[^A-Za-z0-9._-]+")
_RELABEL_FIELDS = (
    "event", "episodes", "transitions", "requests", "seconds", "reward_change", "hidden_change",
)  # fmt: skip


def _rfc3339(timestamp: float | None) -> str | None:
    if timestamp is None:
        return None
    return datetime.fromtimestamp(timestamp, UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def _int(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and math.isfinite(value) and value == int(value):
        return int(value)
    return None


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _str(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None


def _parse(line: bytes) -> Record | None:
    try:
        value = orjson.loads(line)
    except orjson.JSONDecodeError:
        try:  # Python's json writes NaN, which orjson does not read
            value = json.loads(line)
        except ValueError:
            return None
    return value if isinstance(value, dict) else None


class JsonLines(Generic[T]):
    """One append-only JSON-lines file, read on from where the last read stopped; ``keep``
    turns each record into what is kept (None: not kept)."""

    def __init__(self, path: Path, keep: Callable[[Record], T | None]) -> None:
        self.path = path
        self._keep = keep
        self._lock = threading.Lock()
        self._file: tuple[int, int] | None = None
        self._offset = 0
        self._records: list[T] = []
        self._table: np.ndarray | None = None

    def _add(self, line: bytes) -> None:
        record = _parse(line) if line.strip() else None
        if record is not None:
            kept = self._keep(record)
            if kept is not None:
                self._records.append(kept)

    def _reset(self, identity: tuple[int, int] | None) -> None:
        self._file, self._offset, self._records, self._table = identity, 0, [], None

    def _read_on(self) -> T | None:
        """Reads the lines written since the last call (under the lock); returns the last
        line if it is not finished but already a whole record (a file written without a
        final newline): that one is not kept, and is read again next time."""
        try:
            stat = self.path.stat()
        except OSError:
            self._reset(None)
            return None
        identity = (stat.st_dev, stat.st_ino)
        if identity != self._file or stat.st_size < self._offset:
            self._reset(identity)
        if stat.st_size <= self._offset:
            return None
        with self.path.open("rb") as source:
            source.seek(self._offset)
            chunk = source.read()
        complete = chunk.rfind(b"\n") + 1
        for n, line in enumerate(chunk[:complete].split(b"\n")):
            self._add(line)
            if n % 512 == 511:
                pace()
        self._offset += complete
        tail = chunk[complete:]
        last = _parse(tail) if tail.strip() else None
        return self._keep(last) if last is not None else None

    def read(self) -> list[T]:
        """Every complete record so far, oldest first (a new list)."""
        with self._lock:
            last = self._read_on()
            records = list(self._records)
        return records if last is None else [*records, last]

    def read_table(self, width: int) -> np.ndarray:
        """The records, tuples of ``width`` numbers, as one (N, width) float array: only the
        rows read since the last call are converted."""
        with self._lock:
            last = self._read_on()
            table = self._table if self._table is not None else np.empty((0, width))
            if len(table) < len(self._records):
                new = np.array(self._records[len(table) :], np.float64).reshape(-1, width)
                table = np.concatenate([table, new])
            self._table = table
        if last is None:
            return table
        return np.concatenate([table, np.array([last], np.float64).reshape(1, width)])


def _episode(record: Record) -> EpisodePoint | None:
    steps = _int(record.get("env_steps"))
    if steps is None:
        return None
    env, served = _num(record.get("env_return")), _num(record.get("served_return"))
    version = _int(record.get("version"))
    return (
        float(steps),
        math.nan if env is None else env,
        math.nan if served is None else served,
        math.nan if version is None else float(version),
    )


def _event(record: Record) -> Record | None:
    return record if isinstance(record.get("event"), str) else None


class LoopFolder:
    """One loop's folder and the readers of its two JSON-lines files."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.status: JsonLines[Record] = JsonLines(directory / "status.jsonl", _event)
        self.episodes: JsonLines[EpisodePoint] = JsonLines(directory / "episodes.jsonl", _episode)

    def episode_table(self) -> np.ndarray:
        """(N, 4): env_steps, env_return, served_return, version of each episode, NaN where
        missing."""
        return self.episodes.read_table(4)

    def state(self) -> Record:
        """``state.json`` (replaced atomically by the loop, so whole or absent); {} without."""
        try:
            value = json.loads((self.directory / "state.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return value if isinstance(value, dict) else {}

    def updated(self) -> float | None:
        """When the loop last wrote one of its files (unix seconds)."""
        times = []
        for name in ("status.jsonl", "episodes.jsonl", "state.json"):
            try:
                times.append((self.directory / name).stat().st_mtime)
            except OSError:
                continue
        return max(times) if times else None


@dataclass
class _Read:
    """One folder as read for one answer."""

    folder: LoopFolder
    state: Record
    events: list[Record]
    episodes: np.ndarray  # N,4: LoopFolder.episode_table
    config: Record

    def first(self, event: str) -> Record | None:
        return next((e for e in self.events if e["event"] == event), None)

    def of(self, event: str) -> list[Record]:
        return [e for e in self.events if e["event"] == event]

    def done(self) -> Record | None:
        """The ``done`` event, if nothing started the loop again after it."""
        for record in reversed(self.events):
            if record["event"] == "done":
                return record
            if record["event"] in ("start", "resume"):
                return None
        return None


def _read(folder: LoopFolder) -> _Read:
    state = folder.state()
    events = folder.status.read()
    episodes = folder.episode_table()
    config = state.get("config")
    if not isinstance(config, dict):
        start = next((e for e in reversed(events) if e["event"] == "start"), None)
        config = start.get("config") if start is not None else None
    return _Read(folder, state, events, episodes, config if isinstance(config, dict) else {})


def _own_name(read: _Read) -> str:
    for value in (read.state.get("loop_id"), read.config.get("loop_id")):
        if isinstance(value, str) and value.strip():
            raw = value
            break
    else:
        raw = read.folder.directory.name
    return _NAME_JUNK.sub("-", raw).strip("-.")[:48] or "loop"


def _summary(name: str, read: _Read, now: float) -> Record:
    config, events = read.config, read.events
    task, arch = _str(config.get("task")), _str(config.get("arch"))
    labels = next((n for e in reversed(events) if (n := _int(e.get("labels"))) is not None), 0)
    reached = [
        _int(events[-1].get("env_steps")) if events else None,
        int(read.episodes[-1, 0]) if len(read.episodes) else None,
        _int(read.state.get("env_steps")),
    ]
    versions: list[int] = []
    for e in read.of("version"):
        v = _int(e.get("version"))
        if v is not None and v not in versions:
            versions.append(v)
    last_mean = next((e for e in reversed(events) if e["event"] in ("labels", "done")), None)
    start = read.first("start")
    updated = read.folder.updated()
    if not events and not read.state:
        status = "not started"
    else:
        status = "finished" if read.done() is not None else "running"
    return {
        "name": name,
        "directory": str(read.folder.directory),
        "status": status,
        "task": task,
        "kind": _str(config.get("kind")),
        "labeller": _str(config.get("labeller")),
        "model": f"{task}-{arch}" if task and arch else None,
        "algo": _str(config.get("algo")),
        "budget": _int(config.get("budget")),
        "labels": labels,
        "env_steps": max((s for s in reached if s is not None), default=0),
        "env_steps_target": _int(config.get("env_steps")),
        "episodes": len(read.episodes),
        "versions": versions,
        "mean_env_return": None if last_mean is None else _num(last_mean.get("mean_env_return")),
        "started_at": _rfc3339(_num(start.get("time")) if start is not None else None),
        "updated_at": _rfc3339(updated),
        "idle_s": None if updated is None else round(max(0.0, now - updated), 3),
    }


def _sampled(n: int, limit: int) -> tuple[int, list[int]]:
    """(every, the indices kept): every ``every``-th of ``n``, the last one always kept."""
    every = max(1, math.ceil(n / limit)) if n else 1
    return every, list(range((n - 1) % every, n, every)) if n else []


def _moving_mean(x: np.ndarray, over: int) -> np.ndarray:
    """The trailing mean over ``over`` values (of those that are numbers; NaN without)."""
    finite = np.isfinite(x)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, x, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(0, i - over)
    n = counts[i] - counts[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[i] - sums[lo]) / np.maximum(n, 1), np.nan)


def _listed(values: np.ndarray) -> list[float | None]:
    """Rounded to 6 decimals, NaN as None (JSON's null)."""
    return [None if v != v else v for v in np.round(values, 6).tolist()]


def _episode_series(table: np.ndarray, limit: int) -> Record:
    every, keep = _sampled(len(table), limit)
    env_mean = _moving_mean(table[:, 1], MEAN_OVER)[keep]
    served_mean = _moving_mean(table[:, 2], MEAN_OVER)[keep]
    kept = table[keep]
    return {
        "total": len(table),
        "every": every,
        "mean_over": MEAN_OVER,
        "env_steps": kept[:, 0].astype(np.int64).tolist(),
        "env_return": _listed(kept[:, 1]),
        "served_return": _listed(kept[:, 2]),
        "version": [None if v != v else int(v) for v in kept[:, 3].tolist()],
        "env_return_mean": _listed(env_mean),
        "served_return_mean": _listed(served_mean),
    }


def _rounds(read: _Read, limit: int) -> list[Record]:
    rounds = []
    for e in read.of("labels"):
        steps, labels = _int(e.get("env_steps")), _int(e.get("labels"))
        if steps is None or labels is None:
            continue
        rounds.append(
            {
                "env_steps": steps,
                "labels": labels,
                "time": _num(e.get("time")),
                "episodes": _int(e.get("episodes")),
                "version": _int(e.get("version")),
                "mean_env_return": _num(e.get("mean_env_return")),
                "asked": _int(e.get("asked")),
                "answered": _int(e.get("answered")),
                "declined": _int(e.get("declined")),
                "sent": _int(e.get("sent")),
            }
        )
    _, keep = _sampled(len(rounds), limit)
    return [rounds[i] for i in keep]


def _gate(value: Any) -> Record | None:
    return value if isinstance(value, dict) else None


def _versions(read: _Read) -> list[Record]:
    relabels: dict[int, Record] = {}
    for e in read.events:
        version = _int(e.get("version"))
        if e["event"] in ("relabel", "stale-buffer") and version is not None:
            relabels[version] = {k: e.get(k) for k in _RELABEL_FIELDS}
    out = []
    for e in read.of("version"):
        version = _int(e.get("version"))
        if version is None:
            continue
        out.append(
            {
                "version": version,
                "labels": _int(e.get("labels")),
                "at_env_steps": _int(e.get("at_env_steps", e.get("env_steps"))),
                "gate": _gate(e.get("gate")),
                "seconds": _num(e.get("seconds")),
                "time": _num(e.get("time")),
                "relabel": relabels.get(version),
            }
        )
    return out


def _retrains(read: _Read) -> list[Record]:
    out = []
    for e in read.of("retrain"):
        steps = _int(e.get("env_steps"))
        if steps is None:
            continue
        out.append(
            {
                "env_steps": steps,
                "labels": _int(e.get("labels")),
                "status": _str(e.get("status")),
                "version": _int(e.get("version")),
                "gate": _gate(e.get("gate")),
                "message": _str(e.get("message")),
                "seconds": _num(e.get("seconds")),
                "time": _num(e.get("time")),
            }
        )
    return out


class LoopFolders:
    """The loop folders one server shows, read on every call (each file from where the last
    read stopped).

    Args:
        directories: the folders (``Settings.loops``); the same folder twice is shown once.
        clock: the time source for ``idle_s`` (tests pass a fake one).
    """

    def __init__(self, directories: Sequence[Path], clock: Callable[[], float] = time.time) -> None:
        unique = dict.fromkeys(Path(d).expanduser().absolute() for d in directories)
        self.folders = [LoopFolder(d) for d in unique]
        self.clock = clock

    def _named(self) -> list[tuple[str, _Read]]:
        named: list[tuple[str, _Read]] = []
        taken: set[str] = set()
        for folder in self.folders:
            read = _read(folder)
            name = base = _own_name(read)
            n = 1
            while name in taken:
                n += 1
                name = f"{base}-{n}"
            taken.add(name)
            named.append((name, read))
        return named

    def summaries(self) -> list[Record]:
        """Each loop's summary (``GET /v1/loops``), in the order the folders were given."""
        now = self.clock()
        return [_summary(name, read, now) for name, read in self._named()]

    def names(self) -> list[str]:
        return [name for name, _ in self._named()]

    def series(self, name: str, limit: int = MAX_POINTS) -> Record | None:
        """Loop ``name``'s series (``GET /v1/loops/{name}``); None for an unknown name."""
        for known, read in self._named():
            if known == name:
                done = read.done()
                return {
                    "loop": _summary(known, read, self.clock()),
                    "config": read.config,
                    "labels": _rounds(read, limit),
                    "versions": _versions(read),
                    "retrains": _retrains(read),
                    "resumes": [
                        {"env_steps": steps, "time": _num(e.get("time"))}
                        for e in read.of("resume")
                        if (steps := _int(e.get("env_steps"))) is not None
                    ],
                    "episodes": _episode_series(read.episodes, limit),
                    "done": done,
                }
        return None
