"""Sessions opened ahead of need and closed behind: :class:`SessionPool` (for the wrappers).

An episode boundary costs two requests, ``DELETE`` of the old session and ``POST`` of the
new one. Made on the spot they would stall the first step of every episode by two round
trips (sixteen for eight vector environments whose episodes end together). The pool sends
them instead without waiting (:meth:`spectator.client.RewardClient.start`): spare sessions are asked
for right after an episode's first step request, and finished sessions are closed as the
next ones start; their answers are read later, when they have long arrived. A spare that sat
idle past the server's TTL answers 410 at its first step and is replaced by the usual
recovery (there is nothing to replay).
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Any

from spectator.client.errors import SESSION_LOST, SpectatorError
from spectator.client.pending_call import PendingCall
from spectator.client.reward_client import RewardClient
from spectator.client.session import Session
from spectator.client.session_state import SessionState

__all__ = ["SessionPool"]

log = logging.getLogger(__name__)


class SessionPool:
    """Spare sessions on one pinned model version.

    Args:
        client: the client to create sessions with.
        model: the model name.
        version: the pinned version (every session of a wrapper uses the same weights).
        spares: how many sessions to keep open ahead of need.
        record: create recorded sessions (for labelling).
    """

    def __init__(
        self,
        client: RewardClient,
        model: str,
        version: int,
        *,
        spares: int = 1,
        record: bool = False,
    ) -> None:
        self.client = client
        self.model = model
        self.version = version
        self.spares = spares
        self.record = record
        self._body: dict[str, Any] = {"model": model, "version": version, "record": record}
        self._ready: deque[PendingCall] = deque()
        self._closing: list[PendingCall] = []

    def take(self) -> Session:
        """A session for a new episode: a spare if one was asked for, else a new one now."""
        self._reap()
        while self._ready:
            try:
                created = self._ready.popleft().result()
            except SpectatorError as exc:
                log.debug("a spare session could not be created (%s); trying another", exc)
                continue
            return Session(self.client, SessionState.from_created(created, keep_history=True))
        return self.client.session(self.model, version=self.version, record=self.record)

    def refill(self) -> None:
        """Asks for spares up to ``spares`` (without waiting for the answers)."""
        while len(self._ready) < self.spares:
            self._ready.append(self.client.start("POST", "/v1/sessions", self._body))

    def release(self, session: Session, *, wait: bool = False) -> bool:
        """Closes a finished episode's session, without waiting for the answer unless
        ``wait`` (a recorded session becomes a stored episode when it is deleted, so whoever
        labels it next must find it stored).

        Returns:
            With ``wait``, whether the server answered the ``DELETE`` with the session's
            summary; else False.
        """
        if session.in_flight is not None:
            session.in_flight.cancel()
        if session.state.closed:
            return False
        session.state.closed = True
        call = self.client.start("DELETE", session.state.path)
        if not wait:
            self._closing.append(call)
            return False
        try:
            call.result()
        except SpectatorError as exc:
            log.debug("closing session %s failed: %s", session.id, exc)
            return False
        return True

    def _reap(self, everything: bool = False) -> None:
        keep = []
        for call in self._closing:
            if everything or call.ready():
                try:
                    call.result()
                except SESSION_LOST:
                    pass
                except SpectatorError as exc:  # the server expires it after its TTL anyway
                    log.debug("closing a session failed: %s", exc)
            else:
                keep.append(call)
        self._closing = keep

    def close(self) -> None:
        """Closes the spares and reads every outstanding answer."""
        while self._ready:
            try:
                created = self._ready.popleft().result()
            except SpectatorError:
                continue
            self.release(
                Session(self.client, SessionState.from_created(created, keep_history=False))
            )
        self._reap(everything=True)
