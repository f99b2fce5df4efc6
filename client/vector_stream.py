"""B sessions stepped together, one ``POST /v1/steps`` per vector step: :class:`VectorStream`.

The engine of the two vector wrappers (:class:`spectator.client.VectorRemoteReward` for gymnasium,
``spectator.client.sb3.VecRemoteReward`` for Stable-Baselines3). Each environment of the vector has
its own session; :meth:`send` writes one request for the states of the environments given
and returns at once (:mod:`spectator.client.pending_call`), and :meth:`collect` reads every answer
sent and returns the rewards and appended states (h, or h and c: ``observe``) of the
environments that had one (and keeps, for an ensemble, the members' std of those rewards:
:attr:`VectorStream.reward_std`). An
environment has at most one request in flight, so several requests can be outstanding (a
partial reset sends its first states separately) without reordering a session's steps.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spectator.client.pending_call import PendingVectorStep
from spectator.client.reward_client import RewardClient
from spectator.client.session import Session
from spectator.client.session_pool import SessionPool
from spectator.client.wire import F32, ModelVersion, Observe, observed_state

__all__ = ["VectorStream"]


class VectorStream:
    """The sessions of ``num_envs`` environments on one pinned model version.

    Args:
        client: the client.
        served: the model version (from :meth:`RewardClient.model`).
        num_envs: B.
        record: create recorded sessions.
        observe: what :meth:`collect` returns per environment: ``"h"``, ``"hc"`` or ``"htc"``.
    """

    def __init__(
        self,
        client: RewardClient,
        served: ModelVersion,
        num_envs: int,
        *,
        record: bool = False,
        observe: Observe = "h",
    ) -> None:
        self.client = client
        self.served = served
        self.num_envs = num_envs
        self.observe = observe
        self.h0 = served.initial_state(observe)  # what a new episode's observation appends
        self.pool = SessionPool(client, served.name, served.version, spares=num_envs, record=record)
        self.sessions: list[Session | None] = [None] * num_envs
        self.steps = np.zeros(num_envs, np.int64)  # index of each env's current state
        self._pending: list[tuple[NDArray[np.intp], PendingVectorStep]] = []
        self._waiting = np.zeros(num_envs, bool)  # a request for this env is in flight
        # Answers read but not collected yet (see settle).
        self._rewards = np.zeros(num_envs, np.float32)
        self._hidden = np.zeros((num_envs, self.h0.shape[0]), np.float32)
        self._std = np.full(num_envs, np.nan, np.float32)
        self._got = np.zeros(num_envs, bool)
        #: Whether the answers carry the members' reward std: an ensemble of K > 1 members
        #: is known from the model's details, any ensemble from its first answer.
        self.ensemble = served.members > 1
        #: The members' std of each reward :meth:`collect` returned last (B,), NaN for the
        #: environments that had none; all NaN for a single model.
        self.reward_std = np.full(num_envs, np.nan, np.float32)

    def restart(self, indices: NDArray[np.intp]) -> None:
        """New episodes in the environments ``indices``: fresh sessions, index 0."""
        for i in indices.tolist():
            self.end_one(i)
            self.sessions[i] = self.pool.take()
            self.steps[i] = 0

    def end(self, indices: NDArray[np.intp]) -> None:
        """The episodes of ``indices`` are over: their sessions are closed."""
        for i in indices.tolist():
            self.end_one(i)

    def end_one(self, i: int) -> None:
        session = self.sessions[i]
        if session is not None:
            if self._waiting[i]:
                self.settle()
            self._got[i] = False
            self.pool.release(session)
            self.sessions[i] = None

    def send(self, indices: NDArray[np.intp], states: F32) -> None:
        """Sends one ``POST /v1/steps`` for the states (k, D) of the environments ``indices``."""
        if indices.size == 0:
            return
        if (self._waiting[indices] | self._got[indices]).any():
            raise RuntimeError("an environment already has a reward request in flight")
        sessions: list[Session] = []
        for i in indices.tolist():
            session = self.sessions[i]
            if session is None:
                raise RuntimeError(f"environment {i} has no episode running: reset it first")
            sessions.append(session)
        pending = self.client.send_vector(sessions, np.asarray(states, dtype=np.float32))
        self._pending.append((indices.copy(), pending))
        self._waiting[indices] = True
        self.pool.refill()

    def settle(self) -> None:
        """Reads every answer in flight and keeps it for :meth:`collect`."""
        pending, self._pending = self._pending, []
        try:
            for indices, step in pending:
                result = step.result()
                self._rewards[indices] = result.rewards
                self._hidden[indices] = observed_state(result.hidden, result.cell, self.observe)
                if result.reward_std is not None:
                    self._std[indices] = result.reward_std
                    self.ensemble = True
                self._got[indices] = True
        finally:
            self._waiting[:] = False

    def collect(self) -> tuple[F32, F32, NDArray[np.bool_]]:
        """Reads every answer in flight: rewards (B,), appended states (B, H or 2H), which
        envs had one (and the rewards' std in :attr:`reward_std`)."""
        self.settle()
        got = self._got.copy()
        rewards = np.where(got, self._rewards, np.float32(0.0)).astype(np.float32)
        hidden = self._hidden.copy()
        self.reward_std = np.where(got, self._std, np.float32(np.nan)).astype(np.float32)
        self._std[got] = np.nan
        self._got[:] = False
        return rewards, hidden, got

    def drop(self, mask: NDArray[np.bool_]) -> None:
        """Forgets the answers of the environments in ``mask`` (their episodes are over)."""
        self.settle()
        self._got[mask] = False

    def discard(self) -> None:
        """Forgets every answer in flight or kept."""
        for _, step in self._pending:
            step.cancel()
        self._pending = []
        self._waiting[:] = False
        self._got[:] = False

    def session_id(self, i: int) -> str | None:
        session = self.sessions[i]
        return session.id if session is not None else None

    def session_ids(self) -> list[str | None]:
        return [s.id if s is not None else None for s in self.sessions]

    def replays(self) -> list[int]:
        return [s.state.replays if s is not None else 0 for s in self.sessions]

    def replays_of(self, i: int) -> int:
        session = self.sessions[i]
        return session.state.replays if session is not None else 0

    def close(self) -> None:
        """Closes every session and reads every outstanding answer."""
        self.discard()
        self.end(np.arange(self.num_envs))
        self.pool.close()
