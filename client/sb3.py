"""Stable-Baselines3 adapter: :class:`VecRemoteReward`, a ``VecEnvWrapper`` over HTTP.

Import it as ``from spectator.client.sb3 import VecRemoteReward``: ``import spectator.client``
does not load this module (nor Stable-Baselines3, nor the torch it needs).

One ``POST /v1/steps`` per vector step scores every sub-environment's state. Timing as
:mod:`spectator.client.reward_wrapper` states it (the reward of a step is the model's reward
for the state the action was taken in; the observation is ``[s_{t+1} ; h_t]``). SB3's vector
environments reset an ended sub-environment at once: the observation returned for it is the
new episode's ``[s_0 ; h0]`` (a new session), and ``infos[i]["terminal_observation"]`` gets
the last state's hidden state appended (``[s_T ; h_{T-1}]``), which is what off-policy
algorithms store as the next observation. ``infos[i]["spectator"]`` is a
:class:`~spectator.client.reward_wrapper.SpectatorInfo` naming the session that scored the step
(with, for an ensemble checkpoint, the members' std of its reward in ``reward_std``).

The request for the next states is written to the socket at the end of
``step_wait``; the next ``step_wait`` steps the environments first and only then waits for
the answer, so the round trip overlaps the agent's own work.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from spectator.client.reward_client import RewardClient, connect
from spectator.client.reward_wrapper import SpectatorInfo, augmented_space
from spectator.client.vector_stream import VectorStream
from spectator.client.wire import Observe

__all__ = ["VecRemoteReward"]


class VecRemoteReward(VecEnvWrapper):
    """Replaces a ``VecEnv``'s rewards with a served model's and appends its hidden state.

    Args:
        venv: the SB3 vector environment (e.g. ``DummyVecEnv``) of the model's task.
        model: the served model (``key-csc``, or ``key-csc@2``).
        url: the server; default ``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``.
        client: a :class:`~spectator.client.RewardClient` to use instead of making one (not closed).
        version: pin a model version (default: the latest when the wrapper is made).
        token: bearer token, when no ``client`` is given.
        record: ask the server to record the episodes: each becomes a stored episode of the
            model's task when its session closes (in the background; ``close()`` waits for
            the last), and the step that ends it puts its id in that env's
            ``info["spectator_episode_id"]``, for ``client.label_episode(episode_id, ret)``.
        observe: append ``"h"`` (default), ``"hc"`` (h and the LSTM cell state c) or
            ``"htc"`` (h and tanh(c)).

    Example (it needs a running server, so it is not a doctest)::

        from stable_baselines3 import DQN
        from stable_baselines3.common.env_util import make_vec_env
        from spectator.tasks import make_env
        venv = VecRemoteReward(make_vec_env(lambda: make_env("key"), 8), "key-csc")
        DQN("MlpPolicy", venv).learn(10_000)
    """

    def __init__(
        self,
        venv: VecEnv,
        model: str,
        *,
        url: str | None = None,
        client: RewardClient | None = None,
        version: int | None = None,
        token: str | None = None,
        record: bool = False,
        observe: Observe = "h",
    ) -> None:
        rc, own, served = connect(
            model, url=url, client=client, version=version, token=token, observe=observe
        )
        size = served.state_size(observe)
        space = augmented_space(venv.observation_space, served.obs_dim, size, served.name)
        super().__init__(venv, observation_space=space)
        self.client = rc
        self._owns_client = own
        self.served = served
        self.stream = VectorStream(rc, served, venv.num_envs, record=record, observe=observe)
        self.record = record
        self._h = np.zeros((venv.num_envs, size), np.float32)
        self._started = False

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        states = np.asarray(obs, dtype=np.float32)  # B,D
        everyone = np.arange(self.num_envs)
        self.stream.discard()
        self.stream.restart(everyone)
        self._h[:] = self.stream.h0
        self.stream.send(everyone, states)
        self._started = True
        self.reset_infos = [
            {**info, "spectator": self._spectator(i, None, self.stream.session_id(i))}
            for i, info in enumerate(self.venv.reset_infos)
        ]
        return self._observe(states)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._started:
            raise RuntimeError("VecRemoteReward: call reset() before step()")
        obs, env_rewards, dones, infos = self.venv.step_wait()
        rewards, hidden, got = self.stream.collect()  # r_t, h_t of the states acted in
        states = np.asarray(obs, dtype=np.float32)  # B,D; s_0 of a new episode where done
        self._h[got] = hidden[got]
        self.stream.steps[got] += 1
        out_infos: list[dict[str, Any]] = []
        stds = self.stream.reward_std
        for i, info in enumerate(infos):
            new = dict(info)
            std = float(stds[i]) if got[i] and not np.isnan(stds[i]) else None
            new["spectator"] = self._spectator(
                i, float(env_rewards[i]), self.stream.session_id(i), std
            )
            if dones[i] and self.record:  # the ended episode, stored once its session closes
                new["spectator_episode_id"] = self.stream.session_id(i)
            if dones[i] and "terminal_observation" in info:
                terminal = np.asarray(info["terminal_observation"], dtype=np.float32)
                new["terminal_observation"] = np.concatenate([terminal, self._h[i]])
            out_infos.append(new)
        ended = np.flatnonzero(dones)
        if ended.size:
            self.stream.restart(ended)  # closes the old sessions in the background
            self._h[ended] = self.stream.h0
        self.stream.send(np.arange(self.num_envs), states)
        return self._observe(states), rewards, np.asarray(dones), out_infos

    def _observe(self, states: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.concatenate([states, self._h], axis=1).astype(np.float32, copy=False)

    def _spectator(
        self,
        i: int,
        env_reward: float | None,
        session_id: str | None,
        reward_std: float | None = None,
    ) -> SpectatorInfo:
        return SpectatorInfo(
            model=self.served.name,
            version=self.served.version,
            t=int(self.stream.steps[i]),
            env_reward=env_reward,
            session_id=session_id,
            replays=self.stream.replays_of(i),
            reward_std=reward_std,
        )

    def close(self) -> None:
        self.stream.close()
        if self._owns_client:
            self.client.close()
        self.venv.close()
