"""The compiled loops of :mod:`spectator.models.relu_dropout` (numba), forward and backward.

Written branch-free (a select, not an ``if``), which LLVM vectorises: on 2 M activations the
forward took 1.6 ms here against 16 ms with a branch.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["backward", "forward"]


@numba.njit(cache=True, nogil=True)
def forward(
    z: np.ndarray, draws: np.ndarray, threshold: np.uint8, scale: np.float32,
    out: np.ndarray, keep: np.ndarray,
) -> None:  # fmt: skip
    """``out = relu(z) · scale`` where ``draws ≥ threshold``, 0 elsewhere; ``keep`` marks the
    units that pass (z > 0 and kept). All arrays flat, of one length."""
    zero = np.float32(0)
    for i in range(z.size):
        v = z[i]
        passes = (v > zero) & (draws[i] >= threshold)
        out[i] = v * scale if passes else zero
        keep[i] = passes


@numba.njit(cache=True, nogil=True)
def backward(grad: np.ndarray, keep: np.ndarray, scale: np.float32, out: np.ndarray) -> None:
    """``out = grad · scale`` where ``keep``, 0 elsewhere (flat arrays of one length)."""
    for i in range(grad.size):
        out[i] = grad[i] * (scale * np.float32(keep[i]))  # a product, not a select: 2× faster
