"""The ``EpisodeRecorder`` wrapper: an environment's episodes stored on the server, labelled
or not, to train a reward model of a task on.

Holds :class:`EpisodeRecorder` and :class:`RecordedEpisode`.

What an episode holds: the states the agent acted in, s_0 … s_{T-1}, as float32 (T, D):
s_0 from ``reset()`` and s_t from the ``step`` that returned it, for every t at which an
action was then taken. The last state s_T (returned by the step that ends the episode) is
left out, as no action is taken in it. This is what :class:`spectator.client.RemoteReward`
pairs a reward with (the reward of ``step(a_t)`` belongs to s_t) and what a recorded
session stores, so a model trained on recorded episodes scores the states a wrapper sends
it. The environment's rewards are paired the same way: ``rewards[t]`` is the reward
``step(a_t)`` returned, the reward of ``observations[t]``.

Label forms (``label``): None stores the episode unlabelled (``POST /v1/episodes``), to label
later with ``client.label_episode(episode_id, ret)``; ``"env"`` labels it with the sum of the
environment's own rewards over the episode; a callable ``f(observations (T, D), rewards
(T,)) -> float`` computes the return (None: store that episode unlabelled). Labelled
episodes go in the task form of ``POST /v1/labels`` (episode and return in one transaction).

Sending: finished episodes are kept and posted in batches every ``flush_every`` episodes
and on :meth:`EpisodeRecorder.close`. Each gets its episode id (a uuid4's hex) when it ends,
so a resent batch stores it once. An episode the server could not be reached for (or that
met a 5xx or 429) stays in :attr:`EpisodeRecorder.unsent` and goes with the next flush; an
episode the server refused (a 4xx for that item, e.g. too many steps) will never be stored
as it is: it moves to :attr:`EpisodeRecorder.rejected` with the server's problem, and a
``RuntimeWarning`` gives the server's message. A whole call refused with a 4xx (a missing
token: 401) is raised, and its episodes stay unsent. Episodes cut short by ``reset()`` or
``close()`` before they end are not stored.
"""

from __future__ import annotations

import logging
import math
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.client.api_calls import is_problem
from spectator.client.errors import (
    TYPE_PREFIX,
    RateLimited,
    RequestError,
    ServerError,
    TransportError,
)
from spectator.client.reward_client import RewardClient
from spectator.client.wire import F32

__all__ = ["EpisodeRecorder", "LabelFunction", "RecordedEpisode"]

log = logging.getLogger(__name__)

#: ``f(observations (T, D) float32, rewards (T,) float64) -> return`` (None: unlabelled).
LabelFunction = Callable[[F32, NDArray[np.float64]], SupportsFloat | None]

_RETRY_LATER = (TransportError, ServerError, RateLimited)


@dataclass(frozen=True, eq=False)
class RecordedEpisode:
    """One finished episode, as it is (or is to be) stored.

    Attributes:
        episode_id: its id on the server.
        observations: s_0 … s_{T-1}, float32 (T, D).
        ret: its return label; None for an unlabelled episode.
    """

    episode_id: str
    observations: F32
    ret: float | None


class EpisodeRecorder(gym.Wrapper[NDArray[Any], Any, NDArray[Any], Any]):
    """Stores the wrapped environment's episodes as episodes of ``task`` on the server.

    Observations, rewards and actions pass through unchanged; the step that ends an episode
    adds its episode id to the info, ``info["spectator_episode_id"]``. Wrap the environment
    of the task's own observations (below any ``RemoteReward``, which appends h).

    Args:
        env: an environment observing a Box of shape (D,), D the task's ``obs_dim``.
        task: the task's name (a built-in task or one made by ``client.create_task``).
        client: a :class:`RewardClient` to use instead of making one (not closed here).
        url: the server, when no ``client`` is given; default ``$SPECTATOR_URL``, else
            ``http://127.0.0.1:8000``.
        token: bearer token (default ``$SPECTATOR_TOKEN``), when no ``client`` is given.
        label: None (store unlabelled), ``"env"`` (the sum of the environment's rewards)
            or a function ``f(observations (T, D), rewards (T,)) -> float | None``.
        source: the stored episodes' and labels' ``source``.
        flush_every: post once this many finished episodes are waiting.

    Attributes:
        episode_ids: the ids of the episodes the server has stored, in order.
        unsent: finished episodes not stored yet (sent with the next flush).
        rejected: ``(episode, problem)`` for each episode the server refused.
        last_episode_id: the id of the last episode that ended (stored or still unsent).

    Raises:
        NotFound: the server has no such task (at construction).
        ValueError: the environment does not observe the task's observations.

    Example (it needs a running server, so it is not a doctest)::

        from spectator.client import EpisodeRecorder
        from spectator.tasks import make_env
        env = EpisodeRecorder(make_env("key"), "key", label="env")
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            done = terminated or truncated
        info["spectator_episode_id"]    # stored with its return at the next flush
        env.close()                     # flushes
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        task: str,
        *,
        client: RewardClient | None = None,
        url: str | None = None,
        token: str | None = None,
        label: Literal["env"] | LabelFunction | None = None,
        source: str = "recorder",
        flush_every: int = 16,
    ) -> None:
        super().__init__(env)
        if not (label is None or label == "env" or callable(label)):
            raise ValueError(f'label must be None, "env" or a function, got {label!r}')
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.task_name = task
        self.label = label
        self.source = source
        self.flush_every = flush_every
        self.client = client if client is not None else RewardClient(url, token=token)
        self._owns_client = client is None
        try:
            spec = self.client.task(task)
            self.obs_dim = int(spec["obs_dim"])
            self._check_space(env.observation_space)
        except BaseException:
            if self._owns_client:
                self.client.close()
            raise
        self.episode_ids: list[str] = []
        self.unsent: list[RecordedEpisode] = []
        self.rejected: list[tuple[RecordedEpisode, dict[str, Any]]] = []
        self.last_episode_id: str | None = None
        self._observations: list[F32] = []  # s_0 … s_t of the episode under way
        self._rewards: list[float] = []
        self._running = False
        self._next_flush = flush_every
        self._closed = False

    def _check_space(self, space: gym.Space[Any]) -> None:
        if not isinstance(space, spaces.Box) or space.shape != (self.obs_dim,):
            raise ValueError(
                f"task {self.task_name!r} has observations of shape ({self.obs_dim},), but "
                f"the environment observes {space}: wrap an environment of the task's own "
                "observations (below any RemoteReward, which appends the model's state)"
            )

    # -- the gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._observations = [self._state(obs)]
        self._rewards = []
        self._running = True
        return obs, info

    def step(self, action: Any) -> tuple[NDArray[Any], SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._running:
            raise RuntimeError(
                "EpisodeRecorder: call reset() before step() (and after an episode ends)"
            )
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._rewards.append(float(reward))
        if not (terminated or truncated):
            self._observations.append(self._state(obs))  # s_{t+1}: an action is taken in it
            return obs, reward, terminated, truncated, info
        self._running = False
        episode = self._finish_episode()
        info = dict(info)
        info["spectator_episode_id"] = episode.episode_id
        if len(self.unsent) >= self._next_flush:
            self._flush_or_keep(final=False)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Flushes the finished episodes (an episode under way is dropped) and closes the
        environment, and the client if the recorder made it."""
        if self._closed:
            return
        self._running = False
        try:
            if self.unsent:
                self._flush_or_keep(final=True)
        finally:
            self._closed = True
            if self._owns_client:
                self.client.close()
            super().close()

    # -- sending -------------------------------------------------------------------------------
    def flush(self) -> list[str]:
        """Posts the unsent episodes now.

        Returns:
            The ids of the episodes stored by this call.

        Raises:
            TransportError: the server could not be reached (the episodes stay unsent).
            APIError: a whole call was refused (the episodes not stored stay unsent).
        """
        if self._closed and self._owns_client:
            raise RuntimeError(
                "EpisodeRecorder is closed, and so is its client: send recorder.unsent with "
                "a client of your own (RewardClient.label_batch / add_episodes)"
            )
        before = len(self.episode_ids)
        labelled = [e for e in self.unsent if e.ret is not None]
        if labelled:
            answer = self.client.label_batch(
                [
                    {
                        "task": self.task_name,
                        "observations": e.observations,
                        "return": e.ret,
                        "episode_id": e.episode_id,
                        "source": self.source,
                    }
                    for e in labelled
                ]
            )
            self._settle(labelled, answer["items"])
        plain = [e for e in self.unsent if e.ret is None]
        if plain:
            items = self.client.add_episodes(
                self.task_name,
                [{"observations": e.observations, "episode_id": e.episode_id} for e in plain],
                source=self.source,
            )
            self._settle(plain, items)
        return self.episode_ids[before:]

    def _settle(self, sent: list[RecordedEpisode], answers: list[dict[str, Any]]) -> None:
        """Moves each sent episode by its answer: stored, refused, or kept for a retry."""
        done: set[str] = set()
        for episode, answer in zip(sent, answers, strict=True):
            if not is_problem(answer):
                self.episode_ids.append(episode.episode_id)
                done.add(episode.episode_id)
                continue
            status = int(answer.get("status", 500))
            if status >= 500 or status == 429:
                continue  # the next flush sends it again
            self.rejected.append((episode, answer))
            done.add(episode.episode_id)
            slug = str(answer.get("type", "")).removeprefix(TYPE_PREFIX)
            warnings.warn(
                f"EpisodeRecorder: the server refused episode {episode.episode_id} of task "
                f"{self.task_name!r} ({episode.observations.shape[0]} steps): {status} "
                f"{slug}: {answer.get('detail', '')} (kept in recorder.rejected, not sent "
                "again)",
                RuntimeWarning,
                stacklevel=4,
            )
        self.unsent = [e for e in self.unsent if e.episode_id not in done]

    def _flush_or_keep(self, *, final: bool) -> None:
        """:meth:`flush`; what may succeed later (no answer, 5xx, 429) is kept for the next
        flush, and a refused call (4xx) is raised."""
        try:
            self.flush()
        except _RETRY_LATER as exc:
            self._next_flush = len(self.unsent) + self.flush_every
            if final:
                warnings.warn(
                    f"EpisodeRecorder: {len(self.unsent)} finished episodes of task "
                    f"{self.task_name!r} could not be sent ({exc}); they are in "
                    "recorder.unsent",
                    RuntimeWarning,
                    stacklevel=3,
                )
            else:
                log.warning(
                    "EpisodeRecorder: %d episodes of task %r not sent yet (%s); retrying "
                    "after %d more episodes",
                    len(self.unsent),
                    self.task_name,
                    exc,
                    self.flush_every,
                )
            return
        except RequestError as exc:
            exc.add_note(
                f"EpisodeRecorder: {len(self.unsent)} episodes of task {self.task_name!r} "
                "not stored; they are in recorder.unsent"
            )
            raise
        self._next_flush = self.flush_every

    # -- helpers -------------------------------------------------------------------------------
    def _state(self, obs: Any) -> F32:
        return np.array(obs, dtype=np.float32, copy=True).reshape(self.obs_dim)

    def _finish_episode(self) -> RecordedEpisode:
        observations = np.stack(self._observations)  # T,D: s_0 … s_{T-1}
        rewards = np.asarray(self._rewards, dtype=np.float64)  # T: rewards[t] of s_t
        self._observations, self._rewards = [], []
        episode = RecordedEpisode(
            uuid.uuid4().hex, observations, self._return(observations, rewards)
        )
        self.unsent.append(episode)
        self.last_episode_id = episode.episode_id
        return episode

    def _return(self, observations: F32, rewards: NDArray[np.float64]) -> float | None:
        if self.label is None:
            return None
        if self.label == "env":
            ret = float(np.sum(rewards))
        else:
            assert callable(self.label)
            value = self.label(observations.copy(), rewards.copy())
            if value is None:
                return None
            ret = float(value)
        if not math.isfinite(ret):
            raise ValueError(f"EpisodeRecorder: the episode's return is not finite ({ret})")
        return ret
