"""A replay buffer that can be relabelled with a new reward model: :class:`EpisodeReplayBuffer`.

An off-policy agent (DQN, SAC) keeps transitions ``([s_t ; h_{t-1}], a_t, r_t, [s_{t+1} ;
h_t])`` scored by the model version that was served when they were collected. When a new
version lands, both the reward and the appended h change meaning: the old transitions
teach the agent a reward function, and a hidden-state code, that no longer exist. This
buffer keeps, beside SB3's arrays, each transition's episode and step index, and each
episode's raw environment states (s_0 … s_k, and s_T once it ended) for as long as any of
its transitions is in the buffer, even after the circular buffer overwrote its first steps.
:meth:`EpisodeReplayBuffer.relabel` then rescores every episode with the new version through
``POST /v1/rewards`` (stateless, equal to streaming them) and rewrites r_t, h_{t-1} and h_t
of every stored transition, so the whole buffer is under one version.

Transitions of episodes still running on the old version when the new one lands (the
service keeps running episodes on their version) are relabelled once those episodes end
(:meth:`EpisodeReplayBuffer.stale_finished`), so the buffer never mixes versions for long.
Only h is appended (``POST /v1/rewards`` answers h, not the cell state).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.buffers import ReplayBuffer

from spectator.client import RewardClient

__all__ = ["EpisodeReplayBuffer", "RelabelResult"]

#: Steps of one ``POST /v1/rewards`` (bodies stay well under the server's 1 MiB default).
MAX_SCORED_STEPS = 20_000
MAX_TRAJECTORIES = 512


@dataclass
class _Stored:
    """One episode's raw states as far as the buffer saw it."""

    states: list[NDArray[np.float32]] = field(default_factory=list)
    terminal: NDArray[np.float32] | None = None  # s_T, once the episode ended
    version: int | None = None  # the version its stored transitions are scored by
    live: int = 0  # transitions of it still in the buffer


@dataclass(frozen=True)
class RelabelResult:
    """What one relabelling did."""

    version: int
    episodes: int
    transitions: int
    requests: int
    #: Mean |r_old − r_new| and mean |h_old − h_new| (over h's features) of the transitions:
    #: how far the stored rewards and appended states were from the new version's.
    reward_change: float | None = None
    hidden_change: float | None = None


class EpisodeReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` plus each transition's episode and step (module docstring).

    Args:
        raw_dim: D, the environment's own observation length (the rest, H, is the model's
            appended h). Everything else is ``ReplayBuffer``'s.
    """

    def __init__(self, *args: Any, raw_dim: int, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.optimize_memory_usage:
            raise ValueError(
                "EpisodeReplayBuffer keeps next observations: optimize_memory_usage=False"
            )
        self.raw_dim = raw_dim
        self.episode_of = np.full((self.buffer_size, self.n_envs), -1, np.int64)
        self.step_of = np.zeros((self.buffer_size, self.n_envs), np.int64)
        self.keys: dict[str, int] = {}
        self.names: dict[int, str] = {}
        self.stored: dict[int, _Stored] = {}
        #: The version every transition is scored by, once relabelled (None: not yet).
        self.version: int | None = None
        self._next_key = 0

    def add(
        self,
        obs: NDArray[Any],
        next_obs: NDArray[Any],
        action: NDArray[Any],
        reward: NDArray[Any],
        done: NDArray[Any],
        infos: list[dict[str, Any]],
    ) -> None:
        pos, D = self.pos, self.raw_dim
        for e, info in enumerate(infos):
            old = int(self.episode_of[pos, e])
            if old >= 0:
                self._forget_one(old)
            episode_id, t, version = info["spectator_loop"]
            key = self.keys.get(episode_id)
            if key is None:
                key = self._next_key
                self._next_key += 1
                self.keys[episode_id] = key
                self.names[key] = episode_id
                self.stored[key] = _Stored(version=version)
            stored = self.stored[key]
            if version != stored.version:  # a transition of another version: relabel it later
                stored.version = version
            while len(stored.states) <= t:
                stored.states.append(np.zeros(D, np.float32))
            stored.states[t] = np.asarray(obs[e, :D], np.float32).copy()
            if done[e]:
                stored.terminal = np.asarray(next_obs[e, :D], np.float32).copy()
            stored.live += 1
            self.episode_of[pos, e] = key
            self.step_of[pos, e] = t
        super().add(obs, next_obs, action, reward, done, infos)

    def _forget_one(self, key: int) -> None:
        stored = self.stored[key]
        stored.live -= 1
        if stored.live <= 0:
            del self.stored[key]
            self.keys.pop(self.names.pop(key), None)

    def stale_finished(self) -> list[int]:
        """Ended episodes whose transitions are scored by another version than the buffer's."""
        return [
            k
            for k, s in self.stored.items()
            if s.terminal is not None and s.version != self.version and self.version is not None
        ]

    def relabel(
        self,
        client: RewardClient,
        model: str,
        version: int,
        h0: NDArray[np.float32],
        keys: list[int] | None = None,
        *,
        measure_only: bool = False,
    ) -> RelabelResult:
        """Rescores ``keys`` (default: every episode in the buffer) with ``model`` v``version``
        and rewrites their transitions' rewards and appended h; the buffer is then under
        ``version`` (:attr:`version`). ``measure_only``: rescore and measure the change, but
        write nothing (what a loop without relabelling logs)."""
        chosen = list(self.stored) if keys is None else [k for k in keys if k in self.stored]
        rewards: dict[int, NDArray[np.float32]] = {}
        hidden: dict[int, NDArray[np.float32]] = {}
        requests = 0
        batch: list[int] = []
        steps = 0

        def flush() -> None:
            nonlocal requests, steps
            if not batch:
                return
            trajectories = [np.stack(self.stored[k].states) for k in batch]
            scored = client.rewards(model, trajectories, version=version)
            for k, r, h in zip(batch, scored.rewards, scored.hidden, strict=True):
                rewards[k] = np.asarray(r, np.float32)
                hidden[k] = np.asarray(h, np.float32).reshape(len(r), -1)
            requests += 1
            batch.clear()
            steps = 0

        for k in chosen:
            n = len(self.stored[k].states)
            if batch and (steps + n > MAX_SCORED_STEPS or len(batch) >= MAX_TRAJECTORIES):
                flush()
            batch.append(k)
            steps += n
        flush()
        upto = self.buffer_size if self.full else self.pos
        where = np.argwhere(np.isin(self.episode_of[:upto], np.array(chosen, np.int64)))
        D = self.raw_dim
        n = len(where)
        new_r = np.zeros(n, np.float32)
        new_h = np.zeros((n, self.observations.shape[-1] - D), np.float32)
        new_prev = np.zeros_like(new_h)
        for i, (pos, e) in enumerate(where.tolist()):
            k, t = int(self.episode_of[pos, e]), int(self.step_of[pos, e])
            new_r[i] = rewards[k][t]
            new_h[i] = hidden[k][t]
            new_prev[i] = h0 if t == 0 else hidden[k][t - 1]
        rows, cols = where[:, 0], where[:, 1]
        reward_change = hidden_change = None
        if n:
            reward_change = float(np.mean(np.abs(self.rewards[rows, cols] - new_r)))
            if new_h.shape[1]:
                hidden_change = float(
                    np.mean(np.abs(self.next_observations[rows, cols, D:] - new_h))
                )
        if not measure_only:
            self.rewards[rows, cols] = new_r
            self.observations[rows, cols, D:] = new_prev
            self.next_observations[rows, cols, D:] = new_h
            for k in chosen:
                self.stored[k].version = version
            if keys is None:
                self.version = version
        return RelabelResult(version, len(chosen), n, requests, reward_change, hidden_change)
