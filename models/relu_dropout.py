"""ReLU then inverted dropout as one pass: :func:`relu_dropout`.

Training a preset with dropout runs ``ReLU`` then :class:`~spectator.models.mil_reward_model.
FastDropout` after every hidden layer, which torch does as five passes over the activations
(the ReLU, the mask made from the draws, the product; backward the product and the ReLU's
threshold), each reading and writing float32. Here the forward is one compiled pass that
reads the layer's output and the mask's 8-bit draws and writes the result and a one-byte
mark of the units that passed; the backward is one pass over the gradient and that mark. It
computes exactly what the two modules compute (the same draws, the same float32 products),
so a training run is unchanged to the bit (tests hold it); what changes is the memory traffic,
which is what these layers cost once a stack of members' activations outgrows the cache.

Used where it applies (:func:`applies`: a float32 CPU tensor, numba installed); elsewhere the
same arithmetic runs as torch operations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from spectator.models import lstm_kernel

__all__ = ["applies", "relu_dropout", "scaled_mask"]


def applies(z: Tensor) -> bool:
    """Whether the compiled pass serves ``z``: float32 on the CPU, numba installed."""
    return lstm_kernel.applies(z)


def scaled_mask(
    draws: np.ndarray, threshold: int, scale: float, out: np.ndarray | None = None
) -> np.ndarray:
    """The dropout mask of these draws (float32: 0 where a draw is below ``threshold``,
    ``scale`` elsewhere), written into ``out`` (a float32 array of their shape) if given."""
    return np.multiply(draws >= threshold, np.float32(scale), dtype=np.float32, out=out)


def _loops() -> Any:
    from spectator.models import _relu_dropout_loops

    return _relu_dropout_loops


class _ReluDropout(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, z: Tensor, draws: np.ndarray, threshold: int, scale: float) -> Tensor:
        zn = z.detach().contiguous().numpy().reshape(-1)
        out = np.empty_like(zn)
        keep = np.empty(zn.size, np.uint8)
        _loops().forward(zn, draws.reshape(-1), np.uint8(threshold), np.float32(scale), out, keep)
        ctx.keep, ctx.scale = keep, scale
        return torch.from_numpy(out).view(z.shape)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None, None]:
        gn = grad.contiguous().numpy().reshape(-1)
        out = np.empty_like(gn)
        _loops().backward(gn, ctx.keep, np.float32(ctx.scale), out)
        return torch.from_numpy(out).view(grad.shape), None, None, None


def relu_dropout(z: Tensor, draws: np.ndarray, threshold: int, scale: float) -> Tensor:
    """``relu(z)`` with the units whose draw is below ``threshold`` dropped and the rest scaled
    by ``scale``: what ``ReLU`` then ``FastDropout`` compute with these draws.

    Args:
        z: a layer's output.
        draws: one uint8 draw per element of ``z`` (its shape, C order).
        threshold: a unit is kept where its draw is at or above this.
        scale: what kept units are multiplied by, ``1 / (1 − rate)``.
    """
    if draws.dtype != np.uint8 or draws.size != z.numel():
        raise ValueError(f"need one uint8 draw per element: {draws.dtype}, {draws.size}")
    if applies(z):
        out: Tensor = _ReluDropout.apply(z, draws, threshold, scale)  # type: ignore[no-untyped-call]
        return out
    mask = scaled_mask(draws.reshape(tuple(z.shape)), threshold, scale)
    return torch.relu(z) * torch.from_numpy(mask).to(z.device, z.dtype)
