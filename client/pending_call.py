"""Requests sent now, answers read later: :class:`PendingCall`, :class:`PendingStep`,
:class:`PendingVectorStep`.

This is how the wrappers hide the network without a thread. ``send`` writes the request on
its own kept-alive connection and returns at once; the server (another process) works
while the agent computes and the environment steps; ``result()`` reads the answer from the
socket, where it has usually been waiting. A background thread would do the same job worse
in CPython: the thread has to win the GIL back from an agent running Python to send the
request or to read the answer, which can take the interpreter's whole switch interval
(5 ms); measured here, a thread made a DQN agent slower than blocking calls did.

Failures are handled when the answer is read: a lost answer or a 503 is resent (with the
same step index: the server answers a repeat without advancing), a lost or expired session
is replayed into a new one. With a transport that cannot split a request from its answer
(``httpx.MockTransport``, Starlette's ``TestClient``), ``send`` makes the whole call at
once, so the semantics are the same and only the overlap is lost.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import httpx

from spectator.client import api_calls
from spectator.client.errors import SESSION_LOST, APIError, SpectatorError, TransportError
from spectator.client.retry_policy import RetryPolicy
from spectator.client.session_state import SessionState
from spectator.client.wire import F32, StepResult, VectorStepResult

if TYPE_CHECKING:
    from spectator.client.keepalive_transport import Exchange

__all__ = [
    "Caller",
    "PendingCall",
    "PendingStep",
    "PendingVectorStep",
    "SteppedSession",
    "VectorStepResult",
]

log = logging.getLogger(__name__)

T = TypeVar("T")


class Caller(Protocol):
    """What the pending calls and the sessions need of their client: its retry policy, the
    blocking and the split call, its error mapping, and the runner of
    :mod:`spectator.client.api_calls`' plans. :class:`~spectator.client.RewardClient` is one."""

    retry: RetryPolicy

    def call(
        self, method: str, path: str, content: bytes | None, *, first_attempt: int = 0
    ) -> Any: ...

    def start(self, method: str, path: str, body: Any = None) -> PendingCall: ...

    def transport_error(
        self, method: str, path: str, exc: httpx.TransportError
    ) -> TransportError: ...

    def api_error(self, response: httpx.Response) -> APIError: ...

    def run(self, plan: api_calls.Plan[T]) -> T: ...


class SteppedSession(Protocol):
    """What a pending step needs of its session: the bookkeeping, the step in flight, and
    the replay into a new session. :class:`~spectator.client.Session` is one."""

    state: SessionState
    in_flight: PendingStep | PendingVectorStep | None

    def recover(self, x: F32, cause: APIError) -> StepResult: ...


class PendingCall:
    """One API call in flight; :meth:`result` gives the decoded answer (with retries)."""

    def __init__(
        self,
        client: Caller,
        method: str,
        path: str,
        content: bytes | None,
        *,
        exchange: Exchange | None = None,
        error: SpectatorError | None = None,
        value: Any = None,
        settled: bool = False,
    ) -> None:
        self.client = client
        self.method = method
        self.path = path
        self.content = content
        self._exchange = exchange
        self._error = error  # a failure still to be retried, or (settled) the final one
        self._value = value
        self._settled = settled

    def ready(self) -> bool:
        """Whether :meth:`result` can answer without waiting for the network."""
        return self._settled or self._exchange is None or self._exchange.ready()

    def result(self) -> Any:
        """The decoded JSON answer, or the :mod:`spectator.client.errors` exception."""
        if not self._settled:
            try:
                self._value = self._finish()
            except SpectatorError as exc:
                self._error = exc
            else:
                self._error = None
            self._settled = True
        if self._error is not None:
            raise self._error
        return self._value

    def _finish(self) -> Any:
        client = self.client
        error = self._error
        if self._exchange is not None:
            exchange, self._exchange = self._exchange, None
            try:
                response = exchange.finish()
                response.read()
            except httpx.TransportError as exc:
                error = client.transport_error(self.method, self.path, exc)
            else:
                if response.is_success:
                    return response.json() if response.content else None
                error = client.api_error(response)
        assert error is not None
        if not client.retry.should_retry(error, 0):
            raise error
        time.sleep(client.retry.delay(0, error))
        return client.call(self.method, self.path, self.content, first_attempt=1)

    def cancel(self) -> None:
        """Reads and drops the answer, if it comes (keeps the connection usable); no retry,
        errors are ignored."""
        if self._settled:
            return
        exchange, self._exchange = self._exchange, None
        if exchange is not None:
            try:
                exchange.finish().read()
            except httpx.TransportError as exc:
                log.debug("%s %s: dropped answer failed: %s", self.method, self.path, exc)
        self._error = SpectatorError(f"{self.method} {self.path}: cancelled")
        self._settled = True


class PendingStep:
    """A session's steps call in flight (from :meth:`spectator.client.Session.send`)."""

    def __init__(self, session: SteppedSession, x: F32, call: PendingCall) -> None:
        self.session = session
        self.x = x  # n,D
        self.call = call
        self._result: StepResult | None = None

    def ready(self) -> bool:
        return self._result is not None or self.call.ready()

    def result(self) -> StepResult:
        """The rewards and hidden states of the steps sent (recovering a lost session)."""
        if self._result is None:
            session = self.session
            try:
                data = self.call.result()
            except SESSION_LOST as exc:
                if not session.state.can_recover():
                    session.in_flight = None
                    raise
                self._result = session.recover(self.x, exc)
            except BaseException:
                session.in_flight = None
                raise
            else:
                self._result = session.state.advance(self.x, data)
            session.in_flight = None
        return self._result

    def cancel(self) -> None:
        """Reads and drops the answer, without recovering a lost session: for a session
        about to be closed (its index may no longer match the server's)."""
        if self._result is None:
            self.call.cancel()
            self.session.in_flight = None


class PendingVectorStep:
    """One ``POST /v1/steps`` in flight (from :meth:`spectator.client.RewardClient.send_vector`)."""

    def __init__(self, sessions: Sequence[SteppedSession], x: F32, call: PendingCall) -> None:
        self.sessions = list(sessions)
        self.x = x  # B,D
        self.call = call
        self._result: VectorStepResult | None = None

    def ready(self) -> bool:
        return self._result is not None or self.call.ready()

    def result(self) -> VectorStepResult:
        """Rewards (B,) and hidden (B, H). A session the server lost or expired is recovered
        by replay; any other item error is raised after the other sessions advanced."""
        if self._result is not None:
            return self._result
        try:
            data = self.call.result()
        finally:
            for session in self.sessions:
                session.in_flight = None
        client = self.call.client
        states = [session.state for session in self.sessions]
        self._result = client.run(api_calls.vector_steps(states, self.x, data))
        return self._result

    def cancel(self) -> None:
        """Reads and drops the answer (for sessions about to be restarted or closed)."""
        if self._result is None:
            self.call.cancel()
            for session in self.sessions:
                session.in_flight = None
