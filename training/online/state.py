"""The loop's durable state and its status log: what makes ``spectator loop`` resumable.

Holds :class:`LoopState` (``state.json`` in the loop's directory) and :class:`StatusLog`
(``status.jsonl``). Every change that a restart must not lose or repeat is written before
the loop acts on it, atomically (a temporary file in the same folder, ``fsync``, then
``os.replace``), so a loop killed at any instant finds the state of one moment or the next,
never half of one:

- a proposal from ``GET /v1/queries`` is written as *asked* before the labeller sees it;
- the labeller's answer is written as *answered* before it is sent to the store;
- once the store acknowledged it, it is *sent*, and only then counts against the budget.

On a restart, answered-but-unsent labels are sent again (the store is idempotent by
episode, preference id and rating), and asked-but-unanswered proposals go back to the
labeller first, before anything new is asked (an oracle labeller answers them as it would
have: its noise is drawn from the item's own seed).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["STATE_FORMAT", "LoopState", "StatusLog", "write_json_atomic"]

STATE_FORMAT = 1


def write_json_atomic(path: Path, data: Any) -> None:
    """Writes ``data`` as JSON to ``path`` so that a crash leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", encoding="utf-8") as out:
        json.dump(data, out, indent=1, sort_keys=True)
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


@dataclass
class LoopState:
    """Everything the loop must remember across a restart (``state.json``).

    Attributes:
        config: the configuration the loop started with (a restart must match it).
        asked: query id → the proposal (``{"kind", "episodes": [ids]}``), not answered yet.
        answered: query id → ``{"kind", "episodes", "label"}``, answered, not yet stored.
        sent: query ids whose labels the store acknowledged (the budget used is their count,
            plus skipped ones are not counted).
        skipped: query ids the labeller declined (never asked again).
        episodes_stored: how many of the agent's episodes were stored (the next one's index).
        versions: every version the loop published or adopted, with its gate figures.
        labels_at_retrain: labels used when the last retrain started.
        env_steps: the agent's environment steps at the last checkpoint.
        rating_thresholds: an oracle rating labeller's thresholds, fixed once.
        loop_id, starts: the loop's id and how often it was started (episode ids are
            ``loop-<loop_id>-s<starts>-<n>``, unique across restarts).
        rounds: labelling rounds run (the seed of each round's query draws).
        people_base: with people labelling, the task's labels in the store at the first start.
        waiting_at: labels used when a retrain last found too few (retried with more).
    """

    config: dict[str, Any] = field(default_factory=dict)
    asked: dict[str, dict[str, Any]] = field(default_factory=dict)
    answered: dict[str, dict[str, Any]] = field(default_factory=dict)
    sent: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    episodes_stored: int = 0
    versions: list[dict[str, Any]] = field(default_factory=list)
    labels_at_retrain: int = 0
    retrains: int = 0
    env_steps: int = 0
    rating_thresholds: list[float] | None = None
    loop_id: str = ""
    starts: int = 0
    rounds: int = 0
    people_base: int | None = None
    waiting_at: int | None = None
    format: int = STATE_FORMAT

    @property
    def labels_used(self) -> int:
        return len(self.sent)

    def seen(self, query_id: str) -> bool:
        """Whether a proposal was asked already (in any state)."""
        return (
            query_id in self.asked
            or query_id in self.answered
            or query_id in set(self.sent)
            or query_id in set(self.skipped)
        )

    def save(self, path: Path) -> None:
        data = asdict(self)
        write_json_atomic(path, data)

    @classmethod
    def load(cls, path: Path) -> LoopState:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != STATE_FORMAT:
            raise ValueError(
                f"{path} is loop state format {data.get('format')!r}; this version reads "
                f"{STATE_FORMAT}: start the loop in a new directory"
            )
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in data.items() if k in known})


class StatusLog:
    """``status.jsonl``: one JSON object per line, appended and flushed (the format is in
    docs/guide/loop.md). Every record has ``event``, ``time`` (unix seconds) and
    ``env_steps``; a reader skips a torn last line."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def write(self, event: str, env_steps: int, **fields: Any) -> dict[str, Any]:
        record = {"event": event, "time": round(time.time(), 3), "env_steps": env_steps, **fields}
        with self.path.open("a", encoding="utf-8") as out:
            out.write(json.dumps(record, sort_keys=True) + "\n")
            out.flush()
            os.fsync(out.fileno())
        return record

    def read(self) -> list[dict[str, Any]]:
        """Every complete record (a torn last line, from a crash mid-write, is skipped)."""
        if not self.path.exists():
            return []
        records = []
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return records
