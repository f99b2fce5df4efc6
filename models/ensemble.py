"""K reward models of one architecture and size, served as one: :class:`EnsembleRewardModel`.

The ensemble's reward is the members' mean; ``step_with_std`` and ``predict_with_std`` also
give the members' spread, ``reward_std`` per step and ``return_std`` per trajectory (sample
standard deviation, ``ddof = 1``, over the K members: the members are a sample of the
models training could have given; a one-member ensemble has std 0).

Each member keeps its own normaliser (members trained on one shared split share one;
members from the paper's repeats, each on its own split, do not) and applies it itself.

The ensemble is a :class:`~spectator.models.MILRewardModel` for everything inference reads
(``config``, ``hidden_size``, ``uses_lstm``, ``cumulative``, ``arch``, ``initial_state``,
``step``, ``predict``, ``predict_step``, ``forward``, ``eval``/``train``, ``parameters``), so
code written for one model (the service's registry and scoring, a checkpoint's ``model``)
takes it unchanged. It has no encoder, LSTM or head of its own: the members do
(``members[k]``); training code, which reaches into those, trains the members.

Streaming state (the layout a session stores, :class:`~spectator.models.StepState`):

- ``h`` and ``c`` are (B, K·H): every member's state side by side, member k's in columns
  ``k·H … (k+1)·H − 1``; ``hidden_size`` is K·H, so the hidden state an agent appends to its
  observation is every member's ``h``. (Appending one member's ``h`` instead, H wide, is the
  other layout the issue names; it could come later as an option.)
- ``prev`` is (B,) as for one model: the members' *mean* previous cumulative prediction for
  the Embedding Space LSTM (zero for the others), which is all the mean reward needs. The
  per-step std of an Embedding Space LSTM ensemble needs each member's previous prediction
  C_k,t−1: its head reads ``h`` alone, so that is ``head_k(h_k,t−1)``, recomputed from the
  state, except at an episode's first step, where it is 0; a state still equal to the
  initial state (every member's h0 and c0, prev 0) is an episode's first step.

``step`` runs the members as one batched model: their weights stacked on a leading member
axis, each layer one batched product (``baddbmm``) over the members. Measured for K = 5
nav2d-size CSC members (one torch thread, inference mode, ``python -m benchmarks.
ensemble_step`` for the rest): 145 µs a step at B = 1 and 288 µs at B = 64, against 610 µs
and 801 µs for the five members stepped one after another (one model alone: 124 µs and 164
µs). The stack is rebuilt when a member's weights change.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from spectator.models.config import ModelConfig
from spectator.models.mil_reward_model import MILOutput, MILRewardModel, StepState
from spectator.models.normaliser import NormaliserSpec

__all__ = ["EnsemblePrediction", "EnsembleRewardModel", "member_std"]


class EnsemblePrediction(NamedTuple):
    """One trajectory scored by an ensemble: the members' mean ``returns`` () and ``rewards``
    (T,), every member's ``hidden`` (T, K·H), and the members' ``return_std`` () and
    ``reward_std`` (T,)."""

    returns: NDArray[np.float32]
    rewards: NDArray[np.float32]
    hidden: NDArray[np.float32]
    return_std: NDArray[np.float32]
    reward_std: NDArray[np.float32]


def member_std(values: Tensor) -> Tensor:
    """Std over the member axis (0) of ``values`` (K, …): ``ddof = 1``, or 0 for one member."""
    if values.shape[0] < 2:
        return torch.zeros_like(values[0])
    return values.std(dim=0, correction=1)


def _shared(config: ModelConfig) -> ModelConfig:
    """What members must agree on: their whole config but the normaliser."""
    return replace(config, normaliser=NormaliserSpec.identity(config.obs_dim))


@dataclass(frozen=True)
class _Stacked:
    """The members' weights on a leading member axis, laid out for ``baddbmm``."""

    shift: Tensor  # K,1,D
    scale: Tensor  # K,1,D
    encoder: list[tuple[Tensor, Tensor]]  # W^T (K, in, out), b (K, 1, out)
    head: list[tuple[Tensor, Tensor]]
    lstm: tuple[Tensor, Tensor, Tensor] | None  # W_ih^T (K,E,4H), W_hh^T (K,H,4H), b (K,1,4H)
    h0: Tensor  # K·H
    c0: Tensor  # K·H


class EnsembleRewardModel(MILRewardModel):
    """K members of one architecture and size (configs equal but for the normaliser).

    Example:
        >>> ensemble = EnsembleRewardModel([build_model(config) for _ in range(5)])
        >>> mean, std, state = ensemble.step_with_std(x_t, ensemble.initial_state(1))
        >>> [p.reward_std for p in ensemble.predict_with_std(trajectories)]
    """

    members: nn.ModuleList

    def __init__(self, members: Sequence[MILRewardModel]) -> None:
        # Not MILRewardModel.__init__: the ensemble has no layers of its own.
        nn.Module.__init__(self)
        members = list(members)
        if not members:
            raise ValueError("an ensemble needs at least one member")
        first = members[0]
        for k, m in enumerate(members):
            if isinstance(m, EnsembleRewardModel):
                raise ValueError(f"member {k} is itself an ensemble; pass its members")
            if type(m) is not type(first) or _shared(m.config) != _shared(first.config):
                raise ValueError(
                    f"member {k} differs from member 0 in more than its normaliser "
                    f"({type(m).__name__} {m.config.arch}/{m.config.preset} against "
                    f"{type(first).__name__} {first.config.arch}/{first.config.preset}): an "
                    "ensemble's members share one architecture, size, observation and label "
                    "scale"
                )
        self.members = nn.ModuleList(members)
        #: Member 0's config: the members share all of it but the normaliser (``configs``).
        self.config = first.config
        # The members' kind, as this instance's own (the base declares them per class).
        self.__dict__.update(
            arch=first.arch, uses_lstm=first.uses_lstm, cumulative=first.cumulative
        )
        self._stack: _Stacked | None = None
        self._stack_key: tuple[int, ...] = ()
        self._params: list[Tensor] = []

    # -- what an ensemble is -----------------------------------------------------------------
    @property
    def configs(self) -> tuple[ModelConfig, ...]:
        """Every member's config (they differ at most in their normalisers)."""
        return tuple(self._member(k).config for k in range(len(self.members)))

    @property
    def member_hidden_size(self) -> int:
        """H, one member's hidden size (0 for the Instance Space NN)."""
        return self._member(0).hidden_size

    @property
    def hidden_size(self) -> int:
        """K·H: every member's hidden state, side by side."""
        return len(self.members) * self.member_hidden_size

    def _member(self, k: int) -> MILRewardModel:
        member = self.members[k]
        assert isinstance(member, MILRewardModel)
        return member

    def extra_repr(self) -> str:
        return f"members={len(self.members)}, arch={self.config.arch!r}"

    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        raise TypeError("an ensemble has no head of its own: ask one of its members")

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        return self._member(0).head_input(e, h)

    def lstm_weights(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        raise TypeError("an ensemble has no LSTM of its own: use members[k].lstm_weights()")

    @contextmanager
    def _inference(self) -> Iterator[None]:
        """Eval mode and ``torch.inference_mode()``, as for one model. ``eval()`` and the
        ``train()`` that restores the mode walk every module of every member (690 µs for five
        nav2d members, about five steps' worth), so they run only where the ensemble or a
        member is in training mode."""
        modes = [self.training, *(m.training for m in self.members)]
        if any(modes):
            self.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            if any(modes):
                nn.Module.train(self, modes[0])
                for m, mode in zip(self.members, modes[1:], strict=True):
                    m.train(mode)

    # -- whole bags ---------------------------------------------------------------------------
    def forward_members(self, x: Tensor, lengths: Tensor) -> MILOutput:
        """Every member on whole bags x (B, T, D): returns (K, B), rewards (K, B, T), hidden
        (K, B, T, H)."""
        outs = [self._member(k)(x, lengths) for k in range(len(self.members))]
        return MILOutput(*(torch.stack(parts) for parts in zip(*outs, strict=True)))

    def forward(self, x: Tensor, lengths: Tensor) -> MILOutput:
        """The members' mean returns (B,) and rewards (B, T); hidden (B, T, K·H)."""
        out = self.forward_members(x, lengths)
        return MILOutput(out.returns.mean(0), out.rewards.mean(0), self._wide(out.hidden))

    @staticmethod
    def _wide(hidden: Tensor) -> Tensor:
        """(K, …, H) → (…, K·H), member k in columns k·H … (k+1)·H − 1."""
        K, H = hidden.shape[0], hidden.shape[-1]
        return hidden.movedim(0, -2).reshape(*hidden.shape[1:-1], K * H)

    def predict_with_std(
        self, trajectories: Sequence[NDArray[Any]] | NDArray[Any]
    ) -> list[EnsemblePrediction]:
        """Scores whole trajectories (T_i, D): the mean, and the members' std, of each."""
        if len(trajectories) == 0:
            return []
        padded, lengths = self._padded(trajectories)
        with self._inference():
            out = self.forward_members(torch.from_numpy(padded), torch.from_numpy(lengths))
            returns, rewards = out.returns.mean(0).numpy(), out.rewards.mean(0).numpy()
            return_std, reward_std = (
                member_std(out.returns).numpy(),
                member_std(out.rewards).numpy(),
            )
            hidden = self._wide(out.hidden).numpy()
        return [
            EnsemblePrediction(
                returns[i], rewards[i, :n], hidden[i, :n], return_std[i], reward_std[i, :n]
            )
            for i, n in enumerate(lengths.tolist())
        ]

    # -- streaming ----------------------------------------------------------------------------
    def _stacked(self) -> _Stacked:
        """The members' weights stacked, rebuilt when any of them changed (in place, by
        ``load_state_dict`` or by ``.to()``)."""
        if not self._params:
            self._params = list(self.parameters())
        key = tuple(p._version for p in self._params)
        if self._stack is None or key != self._stack_key:
            self._stack = self._build_stack()
            self._stack_key = key
        return self._stack

    def _build_stack(self) -> _Stacked:
        members = [self._member(k) for k in range(len(self.members))]

        def linears(name: str) -> list[tuple[Tensor, Tensor]]:
            per_member = [
                [m for m in getattr(member, name) if isinstance(m, nn.Linear)] for member in members
            ]
            return [
                (
                    torch.stack([layer.weight.detach().t() for layer in layers]).contiguous(),
                    torch.stack([layer.bias.detach() for layer in layers])[:, None, :],
                )
                for layers in zip(*per_member, strict=True)
            ]

        lstm = None
        first = members[0]
        h0 = c0 = first.normaliser.shift.new_zeros(0)
        if self.uses_lstm:
            weights = [m.lstm_weights() for m in members]
            lstm = (
                torch.stack([w[0].detach().t() for w in weights]).contiguous(),
                torch.stack([w[1].detach().t() for w in weights]).contiguous(),
                torch.stack([(w[2] + w[3]).detach() for w in weights])[:, None, :],
            )
            h0 = torch.cat([m.h0.detach() for m in members])
            c0 = torch.cat([m.c0.detach() for m in members])
        return _Stacked(
            shift=torch.stack([m.normaliser.shift for m in members])[:, None, :],
            scale=torch.stack([m.normaliser.scale for m in members])[:, None, :],
            encoder=linears("encoder"),
            head=linears("head"),
            lstm=lstm,
            h0=h0,
            c0=c0,
        )

    def _apply(self, fn: Any, recurse: bool = True) -> Any:
        self._params, self._stack = [], None  # .to(), .double(): new tensors
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call]

    def load_state_dict(
        self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False
    ) -> Any:
        self._params, self._stack = [], None  # assign=True swaps the parameters
        return super().load_state_dict(state_dict, strict, assign)

    def initial_state(self, batch_size: int) -> StepState:
        """Every member's learnt (h0, c0) side by side, (B, K·H) each, and prev = 0 (B,)."""
        s = self._stacked()
        return StepState(
            s.h0.expand(batch_size, -1).clone(),
            s.c0.expand(batch_size, -1).clone(),
            s.shift.new_zeros(batch_size),
        )

    def _head(self, s: _Stacked, z: Tensor) -> Tensor:
        last = len(s.head) - 1
        for i, (w, b) in enumerate(s.head):
            z = torch.baddbmm(b, z, w)
            if i < last:
                z = F.relu(z)
        return self._member(0)._output(z)  # K,B: the members share the output activation

    def _step_members(self, x_t: Tensor, state: StepState) -> tuple[Tensor, StepState]:
        """Each member's output (K, B) for x_t (B, D) (C_t for the Embedding Space LSTM,
        the reward otherwise), and the next state (prev left as it was)."""
        if x_t.shape[-1] != self.config.obs_dim:
            raise ValueError(self._dim_message(x_t.shape[-1]))
        s = self._stacked()
        K, B, H = len(self.members), x_t.shape[0], self.member_hidden_size
        e = (x_t[None] - s.shift) / s.scale  # K,B,D
        for w, b in s.encoder:
            e = F.relu(torch.baddbmm(b, e, w))  # K,B,E
        h, c = state.h, state.c
        if s.lstm is not None:
            w_ih, w_hh, bias = s.lstm
            hk = h.view(B, K, H).transpose(0, 1)  # K,B,H
            ck = c.view(B, K, H).transpose(0, 1)
            gates = torch.baddbmm(torch.baddbmm(bias, e, w_ih), hk, w_hh)  # K,B,4H: i, f, g, o
            i, f, g, o = gates.chunk(4, dim=-1)
            ck = torch.sigmoid(f) * ck + torch.sigmoid(i) * torch.tanh(g)
            hk = torch.sigmoid(o) * torch.tanh(ck)
            h = hk.transpose(0, 1).reshape(B, K * H)
            c = ck.transpose(0, 1).reshape(B, K * H)
        else:
            hk = e.new_zeros(K, B, 0)
        out = self._head(s, self.head_input(e, hk))  # K,B
        return out, StepState(h, c, state.prev)

    def step(self, x_t: Tensor, state: StepState) -> tuple[Tensor, StepState]:
        """One step of B sessions: x_t (B, D) → the members' mean reward (B,), the next state."""
        out, new = self._step_members(x_t, state)
        mean = out.mean(0)
        if self.cumulative:
            return mean - state.prev, new._replace(prev=mean)
        return mean, new

    def step_with_std(self, x_t: Tensor, state: StepState) -> tuple[Tensor, Tensor, StepState]:
        """``step``, and the members' std of this step's reward (B,)."""
        out, new = self._step_members(x_t, state)
        mean = out.mean(0)
        if not self.cumulative:
            return mean, member_std(out), new
        return mean - state.prev, member_std(out - self._previous(state)), new._replace(prev=mean)

    def _previous(self, state: StepState) -> Tensor:
        """Each member's previous cumulative prediction C_k,t−1 (K, B): its head on its
        previous h, or 0 where the state is the initial one (an episode's first step)."""
        s = self._stacked()
        K, B, H = len(self.members), state.h.shape[0], self.member_hidden_size
        prev = self._head(s, state.h.view(B, K, H).transpose(0, 1))  # the head reads h alone
        first = (state.h == s.h0).all(1) & (state.c == s.c0).all(1) & (state.prev == 0)
        return prev.masked_fill(first, 0.0)
