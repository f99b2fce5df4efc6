"""The agent's environment in the loop: served rewards whose model version changes between
episodes, never within one: :class:`LoopVecReward`.

``spectator.client.sb3.VecRemoteReward`` stays on one model version for its life. In the
loop a new version lands while the agent trains, so this wrapper keeps one
:class:`~spectator.client.vector_stream.VectorStream` (sessions pinned to one version) per
version in use, and each sub-environment takes the **adopted** version (:meth:`adopt`) when
its next episode starts: running episodes finish on the version they started with, new
episodes start on the new one (the service pins each session to its version, so this holds
on the server too). A version's stream is closed once no episode runs on it.

Before the first version exists (cold start, :meth:`adopt` not called yet) episodes run
without a model: reward 0 and h = 0 appended, so the observation space is the same
``[s ; h]`` from the first step to the last.

Each step's info carries ``info["spectator_loop"] = (episode id, t, version)`` (what the
replay buffer of :mod:`spectator.training.online.replay` keeps per transition), and an
episode that ends is queued in :attr:`finished` as an :class:`Episode`: its states
s_0 … s_{T-1} (what a recorded session stores), the version that scored every step of it,
its served return and the environment's own return (the oracle's, for a built-in task).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from spectator.client import RewardClient
from spectator.client.reward_wrapper import augmented_space
from spectator.client.vector_stream import VectorStream

__all__ = ["Episode", "LoopVecReward"]


@dataclass
class Episode:
    """One episode of one sub-environment, as it ran."""

    episode_id: str
    version: int | None
    states: list[NDArray[np.float32]] = field(default_factory=list)
    served_return: float = 0.0
    env_return: float = 0.0

    @property
    def observations(self) -> NDArray[np.float32]:
        """s_0 … s_{T-1}, (T, D)."""
        return np.stack(self.states).astype(np.float32)


class LoopVecReward(VecEnvWrapper):
    """Served rewards and h appended, the model version adopted at each episode's start.

    Args:
        venv: the task's SB3 vector environment (its own observations, D features).
        model: the served model's name, ``<task>-<arch>``.
        client: the client to the server.
        hidden_size: H, the length of the appended state (the architecture's; 0 for isnn).
        episode_prefix: the stem of the episodes' ids (``<prefix>-<n>``); a restart must use
            a new one, so that no id is used for two episodes.
    """

    def __init__(
        self,
        venv: VecEnv,
        model: str,
        client: RewardClient,
        hidden_size: int,
        episode_prefix: str,
    ) -> None:
        obs_dim = int(np.prod(venv.observation_space.shape or (0,)))
        space = augmented_space(venv.observation_space, obs_dim, hidden_size, model)
        super().__init__(venv, observation_space=space)
        self.model = model
        self.client = client
        self.obs_dim = obs_dim
        self.hidden_size = hidden_size
        self.prefix = episode_prefix
        self.adopted: int | None = None
        self.streams: dict[int, VectorStream] = {}
        self.versions: list[int | None] = [None] * self.num_envs
        self.episodes: list[Episode | None] = [None] * self.num_envs
        self.finished: list[Episode] = []
        self.started = 0
        self._h = np.zeros((self.num_envs, hidden_size), np.float32)
        self._h0 = np.zeros(hidden_size, np.float32)
        self._ready = False

    # -- versions ------------------------------------------------------------------------------
    def adopt(self, version: int) -> None:
        """New episodes start on ``version`` from now on (running ones finish on theirs)."""
        if version in self.streams or version == self.adopted:
            self.adopted = version
            return
        served = self.client.model(self.model, version=version)
        size = served.state_size("h")
        if size != self.hidden_size or served.obs_dim != self.obs_dim:
            raise ValueError(
                f"{self.model} v{version} observes {served.obs_dim} features and has a hidden "
                f"state of {size}; the agent was built for {self.obs_dim} and {self.hidden_size}"
            )
        self.streams[version] = VectorStream(self.client, served, self.num_envs)
        self.adopted = version

    def h0_of(self, version: int | None) -> NDArray[np.float32]:
        if version is None:
            return self._h0
        return self.streams[version].h0

    def _retire_unused(self) -> None:
        for version in list(self.streams):
            if version != self.adopted and version not in self.versions:
                self.streams.pop(version).close()

    # -- episodes ------------------------------------------------------------------------------
    def _begin(self, i: int) -> None:
        version = self.adopted
        self.versions[i] = version
        self.episodes[i] = Episode(f"{self.prefix}-{self.started:06d}", version)
        self.started += 1
        if version is not None:
            self.streams[version].restart(np.array([i]))
        self._h[i] = self.h0_of(version)

    def _end(self, i: int) -> None:
        version = self.versions[i]
        if version is not None:
            self.streams[version].end(np.array([i]))
        self.versions[i] = None

    def _send(self, states: NDArray[np.float32]) -> None:
        for version, stream in self.streams.items():
            envs = np.array([i for i, v in enumerate(self.versions) if v == version], np.intp)
            stream.send(envs, states[envs])

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        states = np.asarray(obs, dtype=np.float32).reshape(self.num_envs, self.obs_dim)  # B,D
        for stream in self.streams.values():
            stream.discard()
        for i in range(self.num_envs):
            self._end(i)
            self._begin(i)
            episode = self.episodes[i]
            assert episode is not None
            episode.states.append(states[i].copy())
        self._retire_unused()
        self._send(states)
        self._ready = True
        return self._observe(states)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._ready:
            raise RuntimeError("LoopVecReward: call reset() before step()")
        obs, env_rewards, dones, infos = self.venv.step_wait()
        states = np.asarray(obs, dtype=np.float32).reshape(self.num_envs, self.obs_dim)  # B,D
        rewards = np.zeros(self.num_envs, np.float32)
        for version, stream in self.streams.items():
            r, hidden, got = stream.collect()  # r_t, h_t of the states acted in
            mine = got & np.array([v == version for v in self.versions])
            rewards[mine] = r[mine]
            self._h[mine] = hidden[mine]
            stream.steps[mine] += 1
        out_infos: list[dict[str, Any]] = []
        for i, info in enumerate(infos):
            episode = self.episodes[i]
            assert episode is not None
            t = len(episode.states) - 1  # the index of the state the action was taken in
            episode.served_return += float(rewards[i])
            episode.env_return += float(env_rewards[i])
            new = dict(info)
            new["spectator_loop"] = (episode.episode_id, t, episode.version)
            if dones[i]:
                if "terminal_observation" in info:
                    terminal = np.asarray(info["terminal_observation"], np.float32).reshape(-1)
                    new["terminal_observation"] = np.concatenate([terminal, self._h[i]])
                new["spectator_episode_id"] = episode.episode_id
                self.finished.append(episode)
            else:
                episode.states.append(states[i].copy())
            out_infos.append(new)
        for i in np.flatnonzero(dones).tolist():
            self._end(i)
            self._begin(i)
            episode = self.episodes[i]
            assert episode is not None
            episode.states.append(states[i].copy())  # the new episode's s_0
        self._retire_unused()
        self._send(states)
        return self._observe(states), rewards, np.asarray(dones), out_infos

    def take_finished(self) -> list[Episode]:
        """The episodes that ended since the last call."""
        done, self.finished = self.finished, []
        return done

    def _observe(self, states: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.concatenate([states, self._h], axis=1).astype(np.float32, copy=False)

    def close(self) -> None:
        for stream in self.streams.values():
            stream.close()
        self.streams.clear()
        self.venv.close()
