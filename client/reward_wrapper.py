"""The timing convention every Spectator reward wrapper follows: :class:`RewardModelWrapper`.

Holds :class:`RewardModelWrapper` (the base of :class:`spectator.client.RemoteReward` and
``spectator.training.LocalReward``), :class:`SpectatorInfo` (``info["spectator"]``) and
:func:`augmented_space`.

Timing (docs/guide/client.md, "Timing: which state a reward belongs to"), the same as
``spectator.tasks.OracleReward`` with ``append_hidden=True``, so that agents trained on
oracle and on learnt rewards are comparable:

- ``reset()`` returns ``[s_0 ; h0]``, where h0 is the model's learnt initial state, and
  sends s_0 to the model at step index 0.
- ``step(a_t)`` returns the reward r_t of the state s_t the action was taken in (the model's
  reward for s_t is emitted before the environment steps; actions are not model inputs)
  and the observation ``[s_{t+1} ; h_t]``, where h_t is the LSTM state after consuming
  s_t. It then sends s_{t+1} at index t + 1, unless the episode has ended: the last state
  of an episode is never scored, as no action is taken in it.

So the k-th ``step`` of an episode returns the reward of s_{k-1}, exactly where
``OracleReward`` returns the oracle's ``R(s_{k-1}, ·)``.

Subclasses only say how a state is scored: :meth:`_send` may start the work and return at
once (the remote wrapper writes the request to the socket as soon as s_t is known),
and :meth:`_receive` waits for it, when the reward is needed, after the environment has
stepped. A wrapper whose episodes the server stores (``RemoteReward(record=True)``) returns
the stored episode's id from :meth:`_finish`, and the step that ends the episode puts it in
``info["spectator_episode_id"]``: that episode holds s_0 … s_{T-1}, the states that were
scored. The observation is returned as float32 (the model's precision), with the hidden
dimensions bounded by ±inf; a model without hidden state (Instance Space NN) appends none.

What is appended (``observe``): ``"h"``, the LSTM's hidden state h_t, as the paper does; or
``"hc"``, h_t and the cell state c_t, the model's whole recurrent state. The learnt reward of
the next step is then a function of the observation, as a Markovian reward must be; with h
alone it need not be, where the model keeps what it remembers in c and its output gate hides
it from h (measured on Charger: docs/paper/rl.md). ``"htc"`` appends h_t and tanh(c_t): the same
information as ``"hc"``, bounded like h (c grows while a model counts, and the agent's
Q-network then sees inputs beyond any it was trained on).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from spectator.client.wire import F32, Observe, check_observe

__all__ = ["RewardModelWrapper", "SpectatorInfo", "augmented_space"]


@dataclass(frozen=True)
class SpectatorInfo:
    """``info["spectator"]``: where a step's reward came from.

    Equality ignores ``session_id`` and ``replays`` (server-side bookkeeping), so two runs
    of the same episode have equal infos (``gymnasium``'s determinism checks compare them),
    and ``reward_std``, which (like the reward) agrees between the served and the in-process
    model only to float32 rounding.

    Attributes:
        model: the model's name (``key-csc``).
        version: the model version that scored the episode.
        t: the step index of the state in the returned observation; a step's reward scored
            the state at index ``t - 1``.
        env_reward: the reward the wrapped environment itself returned this step (the
            oracle's, for an ``OracleReward``); None after ``reset``.
        session_id: the server's session id (None in-process).
        replays: how many times the episode was replayed into a new session.
        reward_std: for an ensemble checkpoint, the members' std of this step's reward
            (their mean is the reward); None for a single model and after ``reset``.
    """

    model: str
    version: int
    t: int
    env_reward: float | None = None
    session_id: str | None = field(default=None, compare=False)
    replays: int = field(default=0, compare=False)
    reward_std: float | None = field(default=None, compare=False)


def augmented_space(space: gym.Space[Any], obs_dim: int, appended: int, name: str) -> spaces.Box:
    """``space`` (a Box of shape (obs_dim,)) with ``appended`` dims of ±inf appended."""
    if not isinstance(space, spaces.Box) or space.shape != (obs_dim,):
        raise ValueError(
            f"{name} scores observations of shape ({obs_dim},), but the environment observes "
            f"{space}: wrap an environment of the model's task (GET /v1/models lists what each "
            "model observes)"
        )
    low = np.concatenate([space.low.astype(np.float32), np.full(appended, -np.inf, np.float32)])
    high = np.concatenate([space.high.astype(np.float32), np.full(appended, np.inf, np.float32)])
    return spaces.Box(low, high, dtype=np.float32)


class RewardModelWrapper(gym.Wrapper[NDArray[Any], Any, NDArray[Any], Any]):
    """Replaces the reward with a reward model's and appends its hidden state h (base class).

    Subclasses implement :meth:`_begin`, :meth:`_send`, :meth:`_receive` and :meth:`_end`.

    Args:
        env: an environment observing what the model observes (a Box of shape (D,)).
        model: the model's name, for infos and messages.
        version: the model version.
        obs_dim: D.
        h0: what the first observation of an episode appends: the learnt initial hidden
            state (H,), or with c (``observe="hc"``/``"htc"``) 2H values; H = 0 appends nothing.
        observe: ``"h"``, ``"hc"`` or ``"htc"`` (see the module's docstring).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        *,
        model: str,
        version: int,
        obs_dim: int,
        h0: F32,
        observe: Observe = "h",
    ) -> None:
        super().__init__(env)
        self.model_name = model
        self.model_version = version
        self.observe = check_observe(observe)
        self.h0 = np.asarray(h0, dtype=np.float32).reshape(-1)
        self.appended_size = int(self.h0.shape[0])  # H, or 2H where c is appended too
        self.observation_space = augmented_space(
            env.observation_space, obs_dim, self.appended_size, model
        )
        self._t = -1  # index of the current state; -1: no episode running

    # -- what subclasses provide ---------------------------------------------------------------
    def _begin(self) -> None:
        """A new episode starts (its first state is sent next)."""
        raise NotImplementedError

    def _send(self, state: F32) -> None:
        """Score ``state`` (D,) at index ``self._t``; may return before the answer."""
        raise NotImplementedError

    def _receive(self) -> tuple[float, F32]:
        """The reward of the state sent last and what to append after it (h, or h and c),
        waiting for them if need be."""
        raise NotImplementedError

    def _end(self) -> None:
        """The episode is over (ended, reset or closed): release what it holds."""
        raise NotImplementedError

    def _finish(self) -> str | None:
        """The episode has ended (terminated or truncated): release it as :meth:`_end` does
        and return the id under which the server stores it, if it does (None here)."""
        self._end()
        return None

    def _session_id(self) -> str | None:
        return None

    def _reward_std(self) -> float | None:
        """The members' std of the reward :meth:`_receive` gave last (an ensemble's), or
        None (a single model)."""
        return None

    def _replays(self) -> int:
        return 0

    # -- the gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if self._t >= 0:
            self._end()
        state = np.asarray(obs, dtype=np.float32)
        self._begin()
        self._t = 0
        self._send(state)
        return self._observe(state, self.h0), self._info(info, None)

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        if self._t < 0:
            raise RuntimeError(
                f"{type(self).__name__}: call reset() before step() (and after an episode ends)"
            )
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        reward, h = self._receive()  # r_t, h_t: for s_t, the state the action was taken in
        self._t += 1
        state = np.asarray(obs, dtype=np.float32)
        out_info = self._info(info, float(env_reward), self._reward_std())
        if terminated or truncated:
            episode_id = self._finish()
            self._t = -1
            if episode_id is not None:
                out_info["spectator_episode_id"] = episode_id
        else:
            self._send(state)
        return self._observe(state, h), reward, bool(terminated), bool(truncated), out_info

    def close(self) -> None:
        if self._t >= 0:
            self._end()
            self._t = -1
        super().close()

    # -- helpers -----------------------------------------------------------------------------
    def _observe(self, state: F32, h: F32) -> NDArray[np.float32]:
        return np.concatenate([state, h]).astype(np.float32, copy=False)

    def _info(
        self, info: dict[str, Any], env_reward: float | None, reward_std: float | None = None
    ) -> dict[str, Any]:
        out = dict(info)
        out["spectator"] = SpectatorInfo(
            model=self.model_name,
            version=self.model_version,
            t=max(self._t, 0),
            env_reward=env_reward,
            session_id=self._session_id(),
            replays=self._replays(),
            reward_std=reward_std,
        )
        return out
