"""The LSTM recurrence of small hidden states as one compiled loop: :func:`lstm_recurrence`.

Every preset's LSTM is 2 units wide, so the work of a step of the recurrence is a few dozen
multiply-adds, and what a library LSTM spends on it is per-step overhead: torch's CPU LSTM
(oneDNN) took 2.2 ms forward and 4.0 ms backward for a batch of 32 nav2d bags of 100 steps,
about half of the whole model's training step (profiled, one thread). Here the input product
``x W_ihᵀ + b`` stays a torch matrix product (one for the whole batch, and one batched
product for a stack of members), and only the recurrence over the steps runs as a loop that
numba compiles, forward and backward, for K independent LSTMs (members) at once.

It computes what :class:`torch.nn.LSTM` computes (gates i, f, g, o in that order of
``weight_hh``'s rows; ``c_t = f ⊙ c_{t−1} + i ⊙ g``, ``h_t = o ⊙ tanh(c_t)``), in float64
inside and float32 out; tests hold it to ``nn.LSTM`` and its gradients to float tolerance.
Padded steps are run like valid ones, as ``nn.LSTM`` runs them: the recurrence is causal, so
they never reach a valid step.

Used where it applies (:func:`applies`: float32 tensors on the CPU, numba installed);
anything else (a GPU, float64) takes ``nn.LSTM``. The compiled code is cached beside this
file where that is writable (numba's ``cache=True``): a process loads it in about a second;
without the cache it compiles it (a few seconds).
"""

from __future__ import annotations

import functools
import importlib.util
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["applies", "lstm_recurrence"]


def applies(*tensors: Tensor) -> bool:
    """Whether :func:`lstm_recurrence` serves these tensors: all float32, all on the CPU, and
    numba installed (it comes with the ``models`` extra)."""
    cpu = all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
    return cpu and _available()


@functools.cache
def _available() -> bool:
    return importlib.util.find_spec("numba") is not None


def _loops() -> Any:
    """The compiled loops' module, imported on first use (numba takes half a second to
    import, which a process that never trains should not pay)."""
    from spectator.models import _lstm_loops

    return _lstm_loops


class _Recurrence(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, xg: Tensor, w_hh: Tensor, h0: Tensor, c0: Tensor) -> Tensor:
        xg_n = xg.detach().contiguous().numpy()
        w_n = w_hh.detach().contiguous().numpy()
        h0_n = h0.detach().contiguous().numpy()
        c0_n = c0.detach().contiguous().numpy()
        K, B, T, G = xg_n.shape
        H = G // 4
        hs = np.empty((K, B, T, H), np.float32)
        cs = np.empty((K, B, T, H), np.float32)
        acts = np.empty((K, B, T, G), np.float32)
        _loops().forward(xg_n, w_n, h0_n, c0_n, hs, cs, acts)
        ctx.arrays = (w_n, h0_n, c0_n, hs, cs, acts)
        return torch.from_numpy(hs)

    @staticmethod
    def backward(ctx: Any, dhs: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        w_n, h0_n, c0_n, hs, cs, acts = ctx.arrays
        K, B, T, H = hs.shape
        dxg = np.empty((K, B, T, 4 * H), np.float32)
        dw = np.zeros(w_n.shape)
        dh0 = np.zeros(h0_n.shape)
        dc0 = np.zeros(c0_n.shape)
        _loops().backward(
            dhs.contiguous().numpy(), w_n, h0_n, c0_n, hs, cs, acts, dxg, dw, dh0, dc0
        )
        as_f32 = (torch.from_numpy(a.astype(np.float32)) for a in (dw, dh0, dc0))
        return (torch.from_numpy(dxg), *as_f32)  # type: ignore[return-value]


def lstm_recurrence(xg: Tensor, w_hh: Tensor, h0: Tensor, c0: Tensor) -> Tensor:
    """Every step's hidden state h (K, B, T, H) of K LSTMs over B bags of T steps each.

    Args:
        xg: the input products ``x W_ihᵀ + b_ih + b_hh`` (K, B, T, 4H), gates i, f, g, o.
        w_hh: each LSTM's recurrent weights (K, 4H, H), as ``nn.LSTM.weight_hh_l0``.
        h0, c0: each LSTM's initial state (K, H), the same for each of its bags.

    Differentiable with respect to all four (float32, CPU: :func:`applies`).
    """
    if xg.dim() != 4 or xg.shape[-1] % 4:
        raise ValueError(f"xg must be (K, B, T, 4H), got {tuple(xg.shape)}")
    K, _, _, G = xg.shape
    state = (K, G // 4)
    if tuple(w_hh.shape) != (K, G, G // 4) or tuple(h0.shape) != state or tuple(c0.shape) != state:
        raise ValueError(
            f"w_hh must be ({K}, {G}, {G // 4}) and h0, c0 ({K}, {G // 4}); got "
            f"{tuple(w_hh.shape)}, {tuple(h0.shape)}, {tuple(c0.shape)}"
        )
    out: Tensor = _Recurrence.apply(xg, w_hh, h0, c0)  # type: ignore[no-untyped-call]
    return out
