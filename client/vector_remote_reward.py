"""The ``VectorRemoteReward`` wrapper: :class:`spectator.client.RemoteReward` for a gymnasium
``VectorEnv``, with one ``POST /v1/steps`` per vector step.

Holds :class:`VectorRemoteReward`. Each sub-environment follows the timing of
:mod:`spectator.client.reward_wrapper` (the reward of a step is the model's reward for the state the
action was taken in; the observation is ``[s_{t+1} ; h_t]``), and every autoreset mode of
gymnasium 1.x is handled:

- ``NEXT_STEP`` (the default): the step after an episode ends returns the new episode's
  ``[s_0 ; h0]`` with reward 0 (no action was taken in a scored state), and starts a new
  session.
- ``SAME_STEP``: the step that ends an episode returns its reward and the new episode's
  ``[s_0 ; h0]``; ``info["final_obs"]`` gets the last observation's hidden state too
  (``[s_T ; h_{T-1}]``).
- ``DISABLED``: ended sub-environments wait for ``reset(options={"reset_mask": mask})``.

``info["spectator"]`` holds per-environment arrays (``session_id``, ``t``, ``env_reward``,
``replays``, and for an ensemble checkpoint ``reward_std``, the members' std of each reward,
NaN where a step scored nothing) with the mask ``info["_spectator"]``, as gymnasium's vector
infos do.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from spectator.client.reward_client import RewardClient, connect
from spectator.client.reward_wrapper import augmented_space
from spectator.client.vector_stream import VectorStream
from spectator.client.wire import F32, Observe

__all__ = ["VectorRemoteReward"]


class VectorRemoteReward(VectorWrapper):
    """Replaces a vector environment's rewards with a served model's and appends h.

    Args:
        env: a gymnasium ``VectorEnv`` of the model's task.
        model: the served model (``key-csc``, or ``key-csc@2``).
        url: the server; default ``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``.
        client: a :class:`RewardClient` to use instead of making one (not closed here).
        version: pin a model version (default: the latest when the wrapper is made).
        token: bearer token, when no ``client`` is given.
        record: ask the server to record the episodes: each becomes a stored episode of the
            model's task when its session closes (in the background; ``close()`` waits for
            the last), and the step that ends it puts its id in
            ``info["spectator_episode_id"][i]`` (``info["_spectator_episode_id"]`` marks
            which), for ``client.label_episode(episode_id, ret)``.
        observe: append ``"h"`` (default), ``"hc"`` (h and the LSTM cell state c) or
            ``"htc"`` (h and tanh(c)).

    Example (it needs a running server, so it is not a doctest)::

        from gymnasium.vector import SyncVectorEnv
        from spectator.tasks import make_env
        envs = VectorRemoteReward(SyncVectorEnv([lambda: make_env("key")] * 8), "key-csc")
        obs, info = envs.reset(seed=0)                             # (8, 4)
        obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
    """

    def __init__(
        self,
        env: VectorEnv[Any, Any, Any],
        model: str,
        *,
        url: str | None = None,
        client: RewardClient | None = None,
        version: int | None = None,
        token: str | None = None,
        record: bool = False,
        observe: Observe = "h",
    ) -> None:
        super().__init__(env)
        self.client, self._owns_client, served = connect(
            model, url=url, client=client, version=version, token=token, observe=observe
        )
        self.served = served
        size = served.state_size(observe)
        self.single_observation_space = augmented_space(
            env.single_observation_space, served.obs_dim, size, served.name
        )
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self.autoreset_mode = AutoresetMode(mode) if isinstance(mode, str) else mode
        self.stream = VectorStream(
            self.client, served, env.num_envs, record=record, observe=observe
        )
        self.record = record
        n = env.num_envs
        self._h = np.zeros((n, size), np.float32)  # what the last observation appended
        self._running = np.zeros(n, bool)  # an episode is under way (a state is in flight)
        self._autoreset = np.zeros(n, bool)  # NEXT_STEP: this step starts a new episode

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")  # before reset pops it
        obs, info = self.env.reset(seed=seed, options=options)
        states = np.asarray(obs, dtype=np.float32)  # B,D
        if mask is None:
            chosen = np.ones(self.num_envs, bool)
            self.stream.discard()
        else:
            chosen = np.asarray(mask, dtype=bool)
            # The others' answers stay kept for their next step.
            self.stream.drop(chosen)
        indices = np.flatnonzero(chosen)
        self.stream.restart(indices)
        self._h[chosen] = self.stream.h0
        self._running[chosen] = True
        self._autoreset[chosen] = False
        self.stream.send(indices, states[indices])
        return self._observe(states), self._info(info, None, self.stream.session_ids())

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], F32, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        obs, env_rewards, terminated, truncated, info = self.env.step(actions)
        rewards, hidden, got = self.stream.collect()  # r_t, h_t of the states acted in
        scored_by = self.stream.session_ids()
        states = np.asarray(obs, dtype=np.float32)  # B,D
        done = np.logical_or(terminated, truncated) & self._running
        self._h[got] = hidden[got]
        self.stream.steps[got] += 1
        mode = self.autoreset_mode
        if mode == AutoresetMode.NEXT_STEP:
            starting = self._autoreset & ~self._running  # their observation is a new s_0
            self._autoreset = done.copy()
        elif mode == AutoresetMode.SAME_STEP:
            starting = done.copy()
            if done.any():
                info = dict(info)
                info["final_obs"] = self._final_obs(info.get("final_obs"), done)
        else:
            starting = np.zeros(self.num_envs, bool)
        self.stream.end(np.flatnonzero(done & ~starting))
        self._running[done] = False
        if starting.any():
            self.stream.restart(np.flatnonzero(starting))  # closes the old sessions too
            self._h[starting] = self.stream.h0
            self._running[starting] = True
        ids = [
            a if g else b for a, b, g in zip(scored_by, self.stream.session_ids(), got, strict=True)
        ]
        out_info = self._info(
            info, np.asarray(env_rewards, dtype=np.float64), ids, self.stream.reward_std
        )
        if self.record and done.any():  # the ended episodes, stored once their sessions close
            ended = np.empty(self.num_envs, dtype=object)
            ended[done] = [scored_by[i] for i in np.flatnonzero(done).tolist()]
            out_info["spectator_episode_id"] = ended
            out_info["_spectator_episode_id"] = done.copy()
        self.stream.send(np.flatnonzero(self._running), states[self._running])
        return (
            self._observe(states),
            rewards,
            np.asarray(terminated, dtype=bool),
            np.asarray(truncated, dtype=bool),
            out_info,
        )

    def _final_obs(self, given: Any, done: NDArray[np.bool_]) -> NDArray[Any]:
        """``info["final_obs"]`` with each last state's h appended: ``[s_T ; h_{T-1}]``."""
        finals = np.empty(self.num_envs, dtype=object)
        for i in np.flatnonzero(done).tolist():
            if given is not None and given[i] is not None:
                state = np.asarray(given[i], dtype=np.float32)
                finals[i] = np.concatenate([state, self._h[i]])
        return finals

    def _observe(self, states: F32) -> NDArray[np.float32]:
        return np.concatenate([states, self._h], axis=1).astype(np.float32, copy=False)

    def _info(
        self,
        info: dict[str, Any],
        env_rewards: NDArray[np.float64] | None,
        session_ids: list[str | None],
        reward_std: F32 | None = None,
    ) -> dict[str, Any]:
        out = dict(info)
        ids = np.empty(self.num_envs, dtype=object)
        ids[:] = session_ids
        out["spectator"] = {
            "session_id": ids,
            "t": self.stream.steps.copy(),
            "env_reward": env_rewards
            if env_rewards is not None
            else np.full(self.num_envs, np.nan),
            "replays": np.array(self.stream.replays(), dtype=np.int64),
        }
        if self.stream.ensemble:  # an ensemble: its members' std of each reward
            out["spectator"]["reward_std"] = (
                reward_std.copy()
                if reward_std is not None
                else np.full(self.num_envs, np.nan, np.float32)
            )
        out["_spectator"] = np.ones(self.num_envs, bool)
        return out

    def close(self, **kwargs: Any) -> None:
        self.stream.close()
        if self._owns_client:
            self.client.close()
        super().close(**kwargs)
