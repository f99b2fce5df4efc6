"""The ``RemoteReward`` wrapper: an environment's reward replaced by a served model's.

Holds :class:`RemoteReward`. Timing as :mod:`spectator.client.reward_wrapper` states it (the reward
of ``step(a_t)`` is the model's reward for s_t, the state the action was taken in; the
observation is ``[s_{t+1} ; h_t]``), identical to ``spectator.tasks.OracleReward`` and to
``spectator.training.LocalReward``.

Latency hiding: the request for s_t is written to the socket as soon as s_t is known (at
``reset``, and in ``step`` right after the environment returns it); ``step`` steps the
environment first and only then reads the answer, so the server's work and the round trip
overlap the agent's own work (action selection, gradient steps) and the simulation. No thread
is involved (:mod:`spectator.client.pending_call` says why). Sessions for the next episode are
asked for, and finished ones closed, the same way (:mod:`spectator.client.session_pool`).

Recovery: when the server has lost the session (404, e.g. an in-memory server restarted)
or expired it (410), the episode so far is replayed into a new session on the same model
version in one request, and the episode continues with the rewards it would have had.

Recording (``record=True``): the server keeps each session's observations, and a recorded
session becomes a stored episode of the model's task when it is deleted; the step that ends
an episode deletes it at once and returns its id in ``info["spectator_episode_id"]`` (also
:attr:`RemoteReward.last_episode_id`), for ``client.label_episode(episode_id, ret)``.

A wrapper stays on one model version for its whole life, the latest when it was made
unless ``key-csc@2`` or ``version=`` picks one, so the reward does not change under an
agent in training when a new version is published.
"""

from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym

from spectator.client.pending_call import PendingStep
from spectator.client.reward_client import RewardClient, connect
from spectator.client.reward_wrapper import RewardModelWrapper
from spectator.client.session import Session
from spectator.client.session_pool import SessionPool
from spectator.client.wire import F32, Observe, StepResult, observed_state

__all__ = ["RemoteReward"]

log = logging.getLogger(__name__)


class RemoteReward(RewardModelWrapper):
    """Replaces the reward with a served model's and appends its hidden state h.

    ``info["spectator"]`` (a :class:`~spectator.client.reward_wrapper.SpectatorInfo`) carries the
    session id and step index, and for an ensemble checkpoint the members' std of the
    step's reward (``reward_std``).

    Args:
        env: an environment of the model's task (observes what the model observes).
        model: the served model (``key-csc``, or ``key-csc@2`` to pin a version).
        url: the server; default ``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``.
        client: a :class:`RewardClient` to use instead of making one (not closed here).
        version: pin a model version (default: the latest when the wrapper is made).
        token: bearer token (default ``$SPECTATOR_TOKEN``), when no ``client`` is given.
        record: ask the server to record the episodes, to label them later: a recorded
            session becomes a stored episode of the model's task when it ends, under the
            session's id. The step that ends an episode waits for that (one round trip) and
            puts the id in ``info["spectator_episode_id"]`` and :attr:`last_episode_id`;
            ``client.label_episode(episode_id, ret)`` then labels it, at any time.
        observe: append ``"h"`` (default, as the paper), ``"hc"``, h and the LSTM cell
            state c: the model's whole recurrent state, or ``"htc"``, h and tanh(c): the
            same state bounded (:mod:`spectator.client.reward_wrapper`).

    Attributes:
        last_episode_id: with ``record=True``, the stored episode id of the last episode that
            ended (terminated or truncated); None before. The episode holds the states that
            were scored, s_0 … s_{T-1} (not the last state s_T, in which no action is taken).

    Example (it needs a running server, so it is not a doctest)::

        from spectator.tasks import make_env
        env = RemoteReward(make_env("key"), "key-csc", url="http://127.0.0.1:8000")
        obs, info = env.reset(seed=0)                  # [x, y, h_1, h_2]
        obs, reward, terminated, truncated, info = env.step(2)
        info["spectator"].session_id, info["spectator"].t

    Recording episodes and labelling them later::

        env = RemoteReward(make_env("key"), "key-csc", record=True)
        ... # run an episode to its end
        env.client.label_episode(env.last_episode_id, 1.0)  # or info["spectator_episode_id"]
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        model: str,
        *,
        url: str | None = None,
        client: RewardClient | None = None,
        version: int | None = None,
        token: str | None = None,
        record: bool = False,
        observe: Observe = "h",
    ) -> None:
        self.client, self._owns_client, served = connect(
            model, url=url, client=client, version=version, token=token, observe=observe
        )
        super().__init__(
            env,
            model=served.name,
            version=served.version,
            obs_dim=served.obs_dim,
            h0=served.initial_state(observe),
            observe=observe,
        )
        self._pool = SessionPool(self.client, served.name, served.version, spares=1, record=record)
        self.record = record
        self.session: Session | None = None
        self._pending: PendingStep | None = None
        self.last_step: StepResult | None = None
        self.last_episode_id: str | None = None

    def _begin(self) -> None:
        self.session = self._pool.take()

    def _send(self, state: F32) -> None:
        assert self.session is not None
        self._pending = self.session.send(state)
        if self._t == 0:
            self._pool.refill()  # after the first step's request, not before it

    def _receive(self) -> tuple[float, F32]:
        assert self._pending is not None
        result = self._pending.result()
        self._pending = None
        self.last_step = result
        return result.reward, observed_state(result.h, result.cell, self.observe)

    def _end(self) -> None:
        self._pending = None
        if self.session is not None:
            self._pool.release(self.session)  # reads any answer still in flight first
            self.session = None

    def _finish(self) -> str | None:
        if not self.record or self.session is None:
            self._end()
            return None
        session, self.session = self.session, None
        self._pending = None
        episode_id = session.id  # after any recovery: the session holding the whole episode
        if not self._pool.release(session, wait=True):
            log.warning(
                "recorded session %s: the server did not confirm its end; its episode is "
                "stored when the server expires the session, unless the server lost it",
                episode_id,
            )
        self.last_episode_id = episode_id
        return episode_id

    def _session_id(self) -> str | None:
        return self.session.id if self.session is not None else None

    def _reward_std(self) -> float | None:
        std = self.last_step.reward_std if self.last_step is not None else None
        return float(std[-1]) if std is not None else None

    def _replays(self) -> int:
        return self.session.state.replays if self.session is not None else 0

    def close(self) -> None:
        super().close()
        self._pool.close()
        if self._owns_client:
            self.client.close()
