"""One episode streamed through the server: :class:`Session` (made by
:meth:`spectator.client.RewardClient.session`).

``step(obs)`` sends the observations with the session's next step index ``t`` and waits for
the answer; ``send(obs)`` sends them and returns a
:class:`~spectator.client.pending_call.PendingStep` to read the answer from later (one step
in flight per session). A session the server has lost (404) or expired (410) is rebuilt by
:meth:`Session.recover`: a new session on the same model version, the whole episode
replayed from ``t = 0`` in one request (chunks of at most :data:`REPLAY_CHUNK`), then the
step that failed. The session talks to its client through
:class:`~spectator.client.pending_call.Caller` (a :class:`~spectator.client.RewardClient`).
"""

from __future__ import annotations

import logging
from types import TracebackType
from typing import Any

from numpy.typing import ArrayLike

from spectator.client import api_calls
from spectator.client.api_calls import REPLAY_CHUNK
from spectator.client.errors import APIError
from spectator.client.pending_call import Caller, PendingStep, PendingVectorStep
from spectator.client.session_state import SessionState, SessionView
from spectator.client.wire import F32, StepResult, as_observations

__all__ = ["REPLAY_CHUNK", "Session"]

log = logging.getLogger(__name__)


class Session(SessionView):
    """One episode on one pinned model version.

    Attributes:
        client: the client that sends its calls (a :class:`~spectator.client.RewardClient`).
        state: the bookkeeping (id, version, ``t``, the episode so far).
        in_flight: the step sent and not read yet, if any.

    Example (it needs a running server, so it is not a doctest)::

        session = client.session("key-csc")
        session.step([[0.15, 0.5], [0.25, 0.5]]).rewards.shape
        # -> (2,)
        pending = session.send([0.35, 0.5])    # returns at once
        pending.result().reward                 # waits for the answer
    """

    def __init__(self, client: Caller, state: SessionState) -> None:
        self.client = client
        self.state = state
        self.in_flight: PendingStep | PendingVectorStep | None = None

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
        return self.client.run(api_calls.replay(self.state, x, cause))

    def label(
        self, ret: float, *, episode_id: str | None = None, source: str | None = None
    ) -> dict[str, Any]:
        """Labels this episode (created with ``record=True``) with its return
        (``POST /v1/sessions/{id}/label``); the server's episode id, ``session-<id>`` unless
        given, makes a resend store it once."""
        self.check_idle()
        return self.client.run(api_calls.label_session(self.state, ret, episode_id, source))

    def close(self) -> dict[str, Any] | None:
        """Ends the episode (``DELETE``): its summary, or None if the server no longer had it."""
        if self.in_flight is not None and not self.state.closed:
            self.in_flight.cancel()
        return self.client.run(api_calls.close_session(self.state))

    def __enter__(self) -> Session:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
