"""The streaming step in plain numpy, for callers that step one or a few sessions at a time.

Holds :class:`NumpyStepper` and, for an :class:`~spectator.models.EnsembleRewardModel`,
:class:`EnsembleNumpyStepper` (what ``NumpyStepper.from_model`` gives for one). For a
single session torch's per-operator dispatch costs more than the arithmetic (we measured 72 µs
against 26 µs for the same maths in numpy), so a server stepping one session per request can
use this path; ``benchmarks/model_step.py`` measures both (docs/benchmarks.md). Results equal
:meth:`MILRewardModel.step` to float32 rounding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from spectator.models.ensemble import EnsembleRewardModel
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["EnsembleNumpyStepper", "NumpyStepper"]

F32 = NDArray[np.float32]


def _np(t: torch.Tensor) -> F32:
    out: F32 = np.array(t.detach().cpu().numpy(), dtype=np.float32)
    return out


@dataclass
class NumpyStepper:
    """Weights copied out of a model; ``step`` mirrors ``MILRewardModel.step``.

    Example:
        >>> stepper = NumpyStepper.from_model(model)
        >>> h, c, prev = stepper.initial_state(1)
        >>> reward, h, c, prev = stepper.step(obs[None], h, c, prev)
    """

    shift: F32
    scale: F32
    encoder: list[tuple[F32, F32]]
    head: list[tuple[F32, F32]]
    lstm: tuple[F32, F32, F32] | None  # W_ih^T (E, 4H), W_hh^T (H, 4H), b_ih + b_hh (4H,)
    h0: F32
    c0: F32
    head_mode: str  # "e", "h" or "eh"
    cumulative: bool
    leaky_slope: float | None
    label_scale: float

    @classmethod
    def from_model(cls, model: MILRewardModel) -> NumpyStepper:
        """The stepper of ``model``: an :class:`EnsembleNumpyStepper` for an ensemble."""
        if isinstance(model, EnsembleRewardModel):
            return EnsembleNumpyStepper.from_ensemble(model)

        def linears(seq: nn.Sequential) -> list[tuple[F32, F32]]:
            return [(_np(m.weight).T.copy(), _np(m.bias)) for m in seq if isinstance(m, nn.Linear)]

        cfg = model.config
        H = model.hidden_size
        lstm = None
        h0 = c0 = np.zeros(0, np.float32)
        if model.uses_lstm:
            w_ih, w_hh, b_ih, b_hh = (_np(w) for w in model.lstm_weights())
            lstm = (w_ih.T.copy(), w_hh.T.copy(), (b_ih + b_hh).astype(np.float32))
            h0, c0 = _np(model.h0), _np(model.c0)
        mode = {"isnn": "e", "emb": "h", "ins": "h", "csc": "eh"}[cfg.arch]
        return cls(
            shift=np.asarray(cfg.normaliser.shift, np.float32),
            scale=np.asarray(cfg.normaliser.scale, np.float32),
            encoder=linears(model.encoder),
            head=linears(model.head),
            lstm=lstm,
            h0=h0.reshape(H),
            c0=c0.reshape(H),
            head_mode=mode,
            cumulative=model.cumulative,
            leaky_slope=cfg.leaky_slope if cfg.output_activation == "leaky_relu" else None,
            label_scale=float(cfg.label_scale),
        )

    def initial_state(self, batch_size: int) -> tuple[F32, F32, F32]:
        """(h, c, prev) for ``batch_size`` new sessions."""
        return (
            np.tile(self.h0, (batch_size, 1)),
            np.tile(self.c0, (batch_size, 1)),
            np.zeros(batch_size, np.float32),
        )

    def __post_init__(self) -> None:
        self._prepare()

    def _prepare(self) -> None:
        """What :meth:`step` reads on every call, worked out once: the LSTM's weights with
        the input, forget and output gates' columns halved, and the affine map that turns
        ``tanh`` of those gates into the sigmoids (see :func:`_gate_affine`)."""
        self._lstm_halved: tuple[F32, F32, F32] | None = None
        if self.lstm is not None:
            w_ih, w_hh, bias = self.lstm
            half = _gate_affine(w_hh.shape[-2])[0]  # 0.5 on i, f, o; 1 on g
            self._lstm_halved = (w_ih * half, w_hh * half, bias * half)
        self._gate_scale, self._gate_shift = _gate_affine(self.h0.shape[-1])
        self._last = len(self.head) - 1

    def step(self, x: F32, h: F32, c: F32, prev: F32) -> tuple[F32, F32, F32, F32]:
        """x (B, D) → rewards (B,), h (B, H), c (B, H), prev (B,).

        Written for the one-session step the service makes on every request (B = 1) as
        much as for batches: a few dozen numpy calls whatever B, each on a fresh array (no
        buffers shared between calls, so threads can step one model at once). The
        arithmetic is the plain step's, operation for operation: sigmoid(x) is
        0.5 (tanh(x / 2) + 1), and halving the gate weights (exact, a power of two) gives
        the same x / 2, so one ``tanh`` over all 4H gates serves the three sigmoids and g.
        """
        e = np.subtract(x, self.shift, dtype=np.float32)
        e /= self.scale
        for w, b in self.encoder:
            e = e @ w
            e += b
            np.maximum(e, 0.0, out=e)  # B,E
        if self._lstm_halved is not None:
            w_ih, w_hh, bias = self._lstm_halved
            H = w_hh.shape[0]
            gates = e @ w_ih
            gates += h @ w_hh
            gates += bias
            np.tanh(gates, out=gates)  # tanh(x / 2) on i, f, o; tanh(g)
            gates *= self._gate_scale
            gates += self._gate_shift  # sigmoid(i), sigmoid(f), tanh(g), sigmoid(o)
            c = gates[:, H : 2 * H] * c
            c += gates[:, :H] * gates[:, 2 * H : 3 * H]
            h = np.tanh(c)
            h *= gates[:, 3 * H :]
        mode = self.head_mode
        z = e if mode == "e" else h if mode == "h" else np.concatenate((e, h), axis=-1)
        for k, (w, b) in enumerate(self.head):
            z = z @ w
            z += b
            if k < self._last:
                np.maximum(z, 0.0, out=z)
        out = z[:, 0]
        if self.leaky_slope is not None:
            out = np.where(out >= 0, out, out * self.leaky_slope)
        out = out * np.float32(self.label_scale)
        if self.cumulative:
            return out - prev, h, c, out
        return out, h, c, prev


def _gate_affine(hidden: int) -> tuple[F32, F32]:
    """(scale, shift) over an LSTM's 4H gates, in torch's order i, f, g, o: 0.5 and 0.5 on
    i, f and o (``0.5 tanh(x / 2) + 0.5`` is sigmoid(x)), 1 and 0 on g (tanh(g) stays)."""
    scale = np.full(4 * hidden, 0.5, np.float32)
    shift = np.full(4 * hidden, 0.5, np.float32)
    scale[2 * hidden : 3 * hidden] = 1.0
    shift[2 * hidden : 3 * hidden] = 0.0
    return scale, shift


class EnsembleNumpyStepper(NumpyStepper):
    """An ensemble's step in numpy: the members' weights stacked on a leading member axis,
    each layer one batched product, as :meth:`EnsembleRewardModel.step` runs them.

    The state is the ensemble's: h and c (B, K·H), member k's in columns k·H … (k+1)·H − 1,
    and prev (B,), the members' mean previous cumulative prediction. ``step`` gives the
    members' mean reward, ``step_with_std`` their std too (``ddof = 1``; 0 for one member).
    Measured for K = 5 nav2d-size CSC members: 86 µs a step at B = 1 and 259 µs at B = 64,
    against 344 µs and 564 µs for the five members' steppers in turn (one model's stepper:
    64 µs and 106 µs; ``python -m benchmarks.ensemble_step``).
    """

    def __init__(self, members: Sequence[NumpyStepper]) -> None:
        # Not the dataclass's __init__: the members' fields, stacked, replace its own.
        first = members[0]
        self.members = len(members)
        self.hidden = first.h0.shape[0]
        self.shift = np.stack([m.shift for m in members])[:, None, :]  # K,1,D
        self.scale = np.stack([m.scale for m in members])[:, None, :]

        def stack(layers: Sequence[list[tuple[F32, F32]]]) -> list[tuple[F32, F32]]:
            return [
                (np.stack([w for w, _ in per]), np.stack([b for _, b in per])[:, None, :])
                for per in zip(*layers, strict=True)
            ]  # W^T (K, in, out), b (K, 1, out)

        self.encoder = stack([m.encoder for m in members])
        self.head = stack([m.head for m in members])
        self.lstm = None
        if first.lstm is not None:
            parts = [m.lstm for m in members if m.lstm is not None]
            self.lstm = (
                np.stack([p[0] for p in parts]),
                np.stack([p[1] for p in parts]),
                np.stack([p[2] for p in parts])[:, None, :],
            )
        self.h0 = np.concatenate([m.h0 for m in members])
        self.c0 = np.concatenate([m.c0 for m in members])
        self.head_mode = first.head_mode
        self.cumulative = first.cumulative
        self.leaky_slope = first.leaky_slope
        self.label_scale = first.label_scale
        self._prepare()

    @classmethod
    def from_ensemble(cls, model: EnsembleRewardModel) -> EnsembleNumpyStepper:
        return cls(
            [NumpyStepper.from_model(m) for m in model.members if isinstance(m, MILRewardModel)]
        )

    def __repr__(self) -> str:
        return f"EnsembleNumpyStepper(members={self.members}, hidden={self.hidden})"

    __eq__ = object.__eq__
    __hash__ = object.__hash__

    def _prepare(self) -> None:
        self._lstm_halved = None
        if self.lstm is not None:
            w_ih, w_hh, bias = self.lstm
            half = _gate_affine(self.hidden)[0]
            self._lstm_halved = (w_ih * half, w_hh * half, bias * half)
        self._gate_scale, self._gate_shift = _gate_affine(self.hidden)
        self._last = len(self.head) - 1

    def _head(self, z: F32) -> F32:
        for k, (w, b) in enumerate(self.head):
            z = z @ w
            z += b
            if k < self._last:
                np.maximum(z, 0.0, out=z)
        out = z[..., 0]
        if self.leaky_slope is not None:
            out = np.where(out >= 0, out, out * self.leaky_slope)
        result: F32 = out * np.float32(self.label_scale)
        return result  # K,B

    def _members(self, x: F32, h: F32, c: F32) -> tuple[F32, F32, F32]:
        """Each member's output (K, B) (C_t for the Embedding Space LSTM), h and c (B, K·H);
        the LSTM as :meth:`NumpyStepper.step` computes it, one batched product per layer."""
        B, K, H = x.shape[0], self.members, self.hidden
        e = np.subtract(np.asarray(x, np.float32)[None], self.shift, dtype=np.float32)
        e /= self.scale  # K,B,D
        for w, b in self.encoder:
            e = e @ w
            e += b
            np.maximum(e, 0.0, out=e)  # K,B,E
        hk = np.zeros((K, B, 0), np.float32)
        if self._lstm_halved is not None:
            w_ih, w_hh, bias = self._lstm_halved
            hk = np.asarray(h, np.float32).reshape(B, K, H).transpose(1, 0, 2)  # K,B,H
            ck = np.asarray(c, np.float32).reshape(B, K, H).transpose(1, 0, 2)
            gates = e @ w_ih
            gates += hk @ w_hh
            gates += bias  # K,B,4H in torch's order i, f, g, o, the i, f, o columns halved
            np.tanh(gates, out=gates)
            gates *= self._gate_scale
            gates += self._gate_shift
            ck = gates[..., H : 2 * H] * ck
            ck += gates[..., :H] * gates[..., 2 * H : 3 * H]
            hk = np.tanh(ck)
            hk *= gates[..., 3 * H :]
            h = hk.transpose(1, 0, 2).reshape(B, K * H)
            c = ck.transpose(1, 0, 2).reshape(B, K * H)
        mode = self.head_mode
        z = e if mode == "e" else hk if mode == "h" else np.concatenate((e, hk), axis=-1)
        return self._head(z), h, c

    def step(self, x: F32, h: F32, c: F32, prev: F32) -> tuple[F32, F32, F32, F32]:
        """x (B, D) → the members' mean rewards (B,), h (B, K·H), c (B, K·H), prev (B,)."""
        out, h, c = self._members(x, h, c)
        mean: F32 = out.mean(0)
        if self.cumulative:
            return mean - prev, h, c, mean
        return mean, h, c, prev

    def step_with_std(self, x: F32, h: F32, c: F32, prev: F32) -> tuple[F32, F32, F32, F32, F32]:
        """``step``'s rewards, the members' std of each (B,), then h, c and prev."""
        out, h_new, c_new = self._members(x, h, c)
        mean: F32 = out.mean(0)
        if not self.cumulative:
            return mean, _member_std(out, mean), h_new, c_new, prev
        return mean - prev, _member_std(out - self._previous(h, c, prev)), h_new, c_new, mean

    def _previous(self, h: F32, c: F32, prev: F32) -> F32:
        """Each member's previous cumulative prediction (K, B): its head on its previous h,
        or 0 where the state is the initial one (an episode's first step)."""
        B, K, H = h.shape[0], self.members, self.hidden
        before = self._head(np.asarray(h, np.float32).reshape(B, K, H).transpose(1, 0, 2))
        first = (h == self.h0).all(1) & (c == self.c0).all(1) & (np.asarray(prev) == 0)
        out: F32 = np.where(first, np.float32(0.0), before)
        return out


def _member_std(values: F32, mean: F32 | None = None) -> F32:
    """Std over the member axis (K, B) → (B,): ``ddof = 1``, 0 for one member. The same
    operations as ``values.std(axis=0, ddof=1)``, without its Python-level wrapper (a tenth
    of a step at B = 1); ``mean``: ``values.mean(0)``, when the caller has it already."""
    k = values.shape[0]
    if k < 2:
        return np.zeros(values.shape[1:], np.float32)
    d = values - (values.mean(0) if mean is None else mean)
    d *= d
    var = d.sum(axis=0)
    var /= np.float32(k - 1)
    out: F32 = np.sqrt(var, out=var)
    return out
