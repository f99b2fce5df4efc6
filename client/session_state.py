"""One session's bookkeeping, without I/O: :class:`SessionState`, shared by the sync and
async sessions.

A session remembers its id, pinned model version, next step index ``t`` and, unless told
not to, the episode so far (observations and the rewards the server gave for them). The
history is what makes recovery possible: when the server has lost the session (404, e.g. an
in-memory server restarted) or expired it (410), the client creates a new session on the
same model version and replays the whole episode in one steps call (chunks of at most
``replay_chunk`` observations); the model is deterministic, so the hidden state is rebuilt
exactly and the episode continues with the rewards it would have had. The replayed rewards
of the steps already taken are compared with the ones given the first time, and a mismatch
(different weights behind the same version) is logged as a warning.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from spectator.client.wire import F32, StepResult, parse_step

__all__ = ["REPLAY_TOLERANCE", "SessionState", "SessionView"]

log = logging.getLogger(__name__)

#: Largest |replayed − original| reward accepted silently (float32 rounding of two code paths).
REPLAY_TOLERANCE = 1e-5


@dataclass
class SessionState:
    """What a session knows about itself; :meth:`advance` records each answer."""

    session_id: str
    model: str
    version: int
    h0: F32
    t: int
    expires_at: str
    record: bool
    keep_history: bool = True
    replays: int = 0
    closed: bool = False

    def __post_init__(self) -> None:
        self._observations: list[F32] = []  # chunks (n, D)
        self._rewards: list[F32] = []  # chunks (n,)

    @classmethod
    def from_created(cls, data: dict[str, Any], *, keep_history: bool) -> SessionState:
        """From a ``POST /v1/sessions`` answer."""
        return cls(
            session_id=str(data["session_id"]),
            model=str(data["model"]),
            version=int(data["version"]),
            h0=np.asarray(data["hidden"], dtype=np.float32).reshape(-1),
            t=int(data["t"]),
            expires_at=str(data.get("expires_at", "")),
            record=bool(data.get("record", False)),
            keep_history=keep_history,
        )

    @property
    def hidden_size(self) -> int:
        return int(self.h0.shape[0])

    @property
    def path(self) -> str:
        return f"/v1/sessions/{self.session_id}"

    def step_body(self, x: F32) -> dict[str, Any]:
        """The body of a steps call for x (n, D) at the current index."""
        return {"t": self.t, "observations": x.tolist()}

    def advance(self, x: F32, data: dict[str, Any], replayed: bool = False) -> StepResult:
        """Records the answer ``data`` to the steps call for x (n, D) sent at ``self.t``."""
        result = parse_step(data, self.t, x.shape[0], replayed)
        self.t = result.t
        if self.keep_history:
            self._observations.append(x.copy())
            self._rewards.append(result.rewards)
        return result

    def history(self) -> F32:
        """The observations streamed so far (t, D)."""
        if not self._observations:
            return np.zeros((0, 0), np.float32)
        return np.concatenate(self._observations)

    # -- recovery ------------------------------------------------------------------------------
    def can_recover(self) -> bool:
        return self.keep_history and not self.closed

    def rebind(self, data: dict[str, Any]) -> None:
        """Points this state at a freshly created session (before its replay)."""
        fresh = SessionState.from_created(data, keep_history=self.keep_history)
        self.session_id = fresh.session_id
        self.expires_at = fresh.expires_at
        self.t = 0
        self.replays += 1

    def replay_plan(self, x: F32, chunk: int) -> Iterator[tuple[int, F32]]:
        """(t, observations) chunks that rebuild the episode and then take x (n, D)."""
        past = self.history()
        full = np.concatenate([past, x]) if past.size else x
        for start in range(0, full.shape[0], chunk):
            yield start, full[start : start + chunk]

    def finish_replay(
        self,
        x: F32,
        rewards: F32,
        hidden: F32,
        cell: F32 | None = None,
        reward_std: F32 | None = None,
    ) -> StepResult:
        """After a replay whose answers were rewards (T + n,), hidden (T + n, H), the last
        answer's cell state (H,) and, for an ensemble, each reward's std (T + n,): records
        x (n, D) and returns its part of the answer."""
        n = x.shape[0]
        past = rewards[:-n]
        if self._rewards:
            before = np.concatenate(self._rewards)
            gap = float(np.max(np.abs(before - past))) if before.size else 0.0
            if gap > REPLAY_TOLERANCE:
                log.warning(
                    "replaying session %s (%s@%d) gave rewards up to %.3g away from the "
                    "original ones: the server may serve other weights under this version",
                    self.session_id,
                    self.model,
                    self.version,
                    gap,
                )
        self.t = int(rewards.shape[0])
        if self.keep_history:
            self._observations.append(x.copy())
            self._rewards.append(rewards[-n:].copy())
        log.info(
            "session recovered: replayed %d steps of %s@%d into %s",
            self.t - n,
            self.model,
            self.version,
            self.session_id,
        )
        std = reward_std[-n:].copy() if reward_std is not None else None
        return StepResult(
            rewards[-n:].copy(),
            hidden[-n:].copy(),
            self.t,
            replayed=True,
            cell=cell,
            reward_std=std,
        )


class SessionView:
    """What both clients' sessions show of their :class:`SessionState` (``self.state``)."""

    state: SessionState

    @property
    def id(self) -> str:
        return self.state.session_id

    @property
    def model(self) -> str:
        return self.state.model

    @property
    def version(self) -> int:
        return self.state.version

    @property
    def t(self) -> int:
        """The next step index (of the answers read so far)."""
        return self.state.t

    @property
    def h0(self) -> F32:
        """The learnt initial hidden state (H,)."""
        return self.state.h0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.id!r}, {self.model}@{self.version}, t={self.t})"
