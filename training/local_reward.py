"""The ``LocalReward`` wrapper: :class:`spectator.client.RemoteReward`, with the model in-process.

Holds :class:`LocalReward`. It is the same
:class:`spectator.client.reward_wrapper.RewardModelWrapper` as the remote wrapper, with the torch
model's streaming step in place of HTTP, so the two follow one timing convention by construction:
``reset`` returns ``[s_0 ; h0]``; the reward of ``step(a_t)`` is the model's reward for s_t, the
state the action was taken in, and the observation is ``[s_{t+1} ; h_t]`` (the same step at which
``spectator.tasks.OracleReward`` pays the oracle's reward). Over whole episodes it gives the rewards
and observations a server gives for the same checkpoint, to float32 rounding (tested). It needs
torch; for users without a server, and as the baseline the client's throughput is measured against.
An ensemble checkpoint steps with ``step_with_std``, so that ``info["spectator"].reward_std`` is
the members' std of each reward, as the served wrapper reports it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from spectator.client.reward_wrapper import RewardModelWrapper
from spectator.client.wire import F32, Observe, observed_state
from spectator.models import Checkpoint, EnsembleRewardModel, StepState, load_checkpoint

__all__ = ["LocalReward"]


class LocalReward(RewardModelWrapper):
    """Replaces the reward with a checkpoint's and appends its hidden state h, in-process.

    ``info["spectator"]`` is a :class:`spectator.client.SpectatorInfo` with ``session_id=None``
    (and, for an ensemble checkpoint, the members' std of the step's reward in ``reward_std``).

    Args:
        env: an environment of the model's task (observes what the model observes).
        checkpoint: a checkpoint path (``models/checkpoints/key-csc/v1.safetensors``) or a
            loaded :class:`spectator.models.Checkpoint`.
        observe: append ``"h"`` (default), ``"hc"`` (h and the LSTM cell state c) or
            ``"htc"`` (h and tanh(c)).

    Example:
        >>> from spectator.tasks import make_env                                  # doctest: +SKIP
        >>> env = LocalReward(make_env("key"), "models/checkpoints/key-csc/v1.safetensors")
        >>> obs, info = env.reset(seed=0)                  # [x, y, h_1, h_2]
        >>> obs, reward, terminated, truncated, info = env.step(2)
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        checkpoint: str | Path | Checkpoint,
        observe: Observe = "h",
    ) -> None:
        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        model = ckpt.model.eval()
        start = model.initial_state(1)
        h0 = observed_state(_row(start.h), _row(start.c), observe)  # H or 2H
        super().__init__(
            env,
            model=ckpt.name,
            version=ckpt.version,
            obs_dim=model.config.obs_dim,
            h0=h0,
            observe=observe,
        )
        self.checkpoint = ckpt
        self._model = model
        self._state: StepState | None = None
        self._last: tuple[float, F32] = (0.0, self.h0)
        self._last_std: float | None = None

    def _begin(self) -> None:
        self._state = None  # predict_step starts from the learnt (h0, c0)

    def _send(self, state: F32) -> None:
        model = self._model
        if isinstance(model, EnsembleRewardModel):
            x = torch.from_numpy(np.asarray(state[None, :], dtype=np.float32))  # 1,D
            with torch.inference_mode():
                start = self._state if self._state is not None else model.initial_state(1)
                mean, std, self._state = model.step_with_std(x, start)
            rewards = mean.numpy()
            self._last_std = float(std[0])
        else:
            rewards, _, self._state = model.predict_step(state[None, :], self._state)  # 1,D
        appended = observed_state(_row(self._state.h), _row(self._state.c), self.observe)
        self._last = (float(rewards[0]), appended)

    def _receive(self) -> tuple[float, F32]:
        return self._last

    def _reward_std(self) -> float | None:
        return self._last_std

    def _end(self) -> None:
        self._state = None


def _row(t: Any) -> F32:
    """The first row of a (1, H) tensor as a float32 numpy copy (H,)."""
    return np.array(t[0].detach().numpy(), dtype=np.float32)
