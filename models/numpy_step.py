"""The streaming step in plain numpy, for callers that step one or a few sessions at a time.

Holds :class:`NumpyStepper`. For a single session torch's per-operator dispatch costs more
than the arithmetic (we measured 72 µs against 26 µs for the same maths in numpy), so a server
stepping one session per request can use this path; ``benchmarks/model_step.py`` measures both
(docs/benchmarks.md). Results equal :meth:`MILRewardModel.step` to float32 rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["NumpyStepper"]

F32 = NDArray[np.float32]


def _np(t: torch.Tensor) -> F32:
    out: F32 = np.array(t.detach().cpu().numpy(), dtype=np.float32)
    return out


def _sigmoid(x: F32) -> F32:
    out: F32 = 0.5 * (np.tanh(0.5 * x) + 1.0)  # no overflow warnings, unlike 1 / (1 + e^-x)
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

    def step(self, x: F32, h: F32, c: F32, prev: F32) -> tuple[F32, F32, F32, F32]:
        """x (B, D) → rewards (B,), h (B, H), c (B, H), prev (B,)."""
        e = (np.asarray(x, np.float32) - self.shift) / self.scale
        for w, b in self.encoder:
            e = np.maximum(e @ w + b, 0.0)  # B,E
        if self.lstm is not None:
            w_ih, w_hh, bias = self.lstm
            gates = e @ w_ih + h @ w_hh + bias  # B,4H in torch's order i, f, g, o
            i, f, g, o = np.split(gates, 4, axis=-1)
            c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
            h = _sigmoid(o) * np.tanh(c)
        z = {"e": e, "h": h}.get(self.head_mode)
        if z is None:
            z = np.concatenate((e, h), axis=-1)
        for k, (w, b) in enumerate(self.head):
            z = z @ w + b
            if k < len(self.head) - 1:
                z = np.maximum(z, 0.0)
        out = z[:, 0]
        if self.leaky_slope is not None:
            out = np.where(out >= 0, out, out * self.leaky_slope)
        out = (out * self.label_scale).astype(np.float32)
        if self.cumulative:
            return out - prev, h, c, out
        return out, h, c, prev
