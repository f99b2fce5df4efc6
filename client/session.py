"""One episode streamed through the server: :class:`Session` (made by
:meth:`client.RewardClient.session`).

``step(obs)`` sends the observations with the session's next step index ``t`` and waits for
the answer; ``send(obs)`` sends them and returns a :class:`~client.pending_call.PendingStep`
to read the answer from later (one step in flight per session). A session the server has
lost (404) or expired (410) is rebuilt by :meth:`Session.recover`: a new session on the same
model version, the whole episode replayed from ``t = 0`` in one request (chunks of at most
:data:`REPLAY_CHUNK`), then the step that failed.
"""

from __future__ import annotations

import logging
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from client.errors import SESSION_LOST, APIError
from client.pending_call import PendingStep, PendingVectorStep
from client.session_state import SessionState
from client.wire import F32, StepResult, as_observations, as_rows, parse_cell

if TYPE_CHECKING:
    from client.reward_client import RewardClient

__all__ = ["REPLAY_CHUNK", "Session"]

log = logging.getLogger(__name__)

#: Observations per steps call when replaying an episode (the server's default limit).
REPLAY_CHUNK = 1024


class Session:
    """One episode on one pinned model version.

    Attributes:
        state: the bookkeeping (id, version, ``t``, the episode so far).
        in_flight: the step sent and not read yet, if any.

    Example:
        >>> session = client.session("key-csc")    # doctest: +SKIP
        >>> session.step([[0.15, 0.5], [0.25, 0.5]]).rewards.shape
        (2,)
        >>> pending = session.send([0.35, 0.5])    # returns at once
        >>> pending.result().reward                 # waits for the answer
    """

    def __init__(self, client: RewardClient, state: SessionState) -> None:
        self.client = client
        self.state = state
        self.in_flight: PendingStep | PendingVectorStep | None = None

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

    def send(self, observations: ArrayLike) -> PendingStep:
        """Sends one observation (D,) or several consecutive ones (n, D); returns at once."""
        self.check_idle()
        x = as_observations(observations)
        call = self.client.start("POST", self.state.path + "/steps", self.state.step_body(x))
        self.in_flight = PendingStep(self, x, call)
        return self.in_flight

    def step(self, observations: ArrayLike) -> StepResult:
        """Advances by one observation (D,) or several consecutive ones (n, D)."""
        return self.send(observations).result()

    def check_idle(self) -> None:
        """Raises if a step of this session is in flight (one at a time per session)."""
        if self.in_flight is not None:
            raise RuntimeError(
                f"session {self.id} has a step in flight: read its result() before sending more"
            )

    def recover(self, x: F32, cause: APIError) -> StepResult:
        """Replays the episode and x (n, D) into a new session on the same model version."""
        log.warning("session %s lost (%s): replaying %d steps", self.id, cause.type, self.t)
        for attempt in range(3):
            created = self.client.create_session(
                self.model, version=self.version, record=self.state.record
            )
            history_len = self.state.t
            self.state.rebind(created)
            rewards: list[F32] = []
            hidden: list[F32] = []
            cell: F32 | None = None
            try:
                for t, chunk in self.state.replay_plan(x, REPLAY_CHUNK):
                    data = self.client.request(
                        "POST", self.state.path + "/steps", {"t": t, "observations": chunk.tolist()}
                    )
                    rewards.append(np.asarray(data["rewards"], np.float32).reshape(-1))
                    hidden.append(as_rows(data["hidden"], chunk.shape[0]))
                    cell = parse_cell(data.get("cell"), hidden[-1].shape[1])
            except SESSION_LOST:
                self.state.t = history_len
                if attempt == 2:
                    raise
                continue
            return self.state.finish_replay(
                x, np.concatenate(rewards), np.concatenate(hidden), cell
            )
        raise AssertionError("unreachable")

    def label(
        self, ret: float, *, episode_id: str | None = None, source: str | None = None
    ) -> dict[str, Any]:
        """Labels this episode (created with ``record=True``) with its return
        (``POST /v1/sessions/{id}/label``); the server's episode id, ``session-<id>`` unless
        given, makes a resend store it once."""
        self.check_idle()
        body: dict[str, Any] = {"return": float(ret)}
        if episode_id is not None:
            body["episode_id"] = episode_id
        if source is not None:
            body["source"] = source
        answer: dict[str, Any] = self.client.request("POST", self.state.path + "/label", body)
        return answer

    def close(self) -> dict[str, Any] | None:
        """Ends the episode (``DELETE``): its summary, or None if the server no longer had it."""
        if self.state.closed:
            return None
        if self.in_flight is not None:
            self.in_flight.cancel()
        self.state.closed = True
        try:
            summary: dict[str, Any] = self.client.request("DELETE", self.state.path)
        except SESSION_LOST:
            return None
        return summary

    def __enter__(self) -> Session:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Session({self.id!r}, {self.model}@{self.version}, t={self.t})"
