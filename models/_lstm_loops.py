"""The compiled loops of :mod:`spectator.models.lstm_kernel` (numba), forward and backward."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["backward", "forward"]


@numba.njit(cache=True, nogil=True)
def _sigmoid(x: float) -> float:
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    z = math.exp(x)
    return z / (1.0 + z)


@numba.njit(cache=True, nogil=True)
def forward(
    xg: np.ndarray, w_hh: np.ndarray, h0: np.ndarray, c0: np.ndarray,
    hs: np.ndarray, cs: np.ndarray, acts: np.ndarray,
) -> None:  # fmt: skip
    """xg (K, B, T, 4H) input products → hs, cs (K, B, T, H) and the gates' activations acts
    (K, B, T, 4H), written in place."""
    K, B, T, G = xg.shape
    H = G // 4
    gates = np.empty(G)
    h = np.empty(H)  # the state after the previous step, as float32 holds it
    c = np.empty(H)
    w = np.empty((G, H))
    for k in range(K):
        for r in range(G):
            for m in range(H):
                w[r, m] = w_hh[k, r, m]
        for b in range(B):
            for m in range(H):
                h[m] = h0[k, m]
                c[m] = c0[k, m]
            for t in range(T):
                for r in range(G):
                    s = np.float64(xg[k, b, t, r])
                    for m in range(H):
                        s += w[r, m] * h[m]
                    gates[r] = s
                for j in range(H):
                    i = _sigmoid(gates[j])
                    f = _sigmoid(gates[H + j])
                    g = math.tanh(gates[2 * H + j])
                    o = _sigmoid(gates[3 * H + j])
                    cs[k, b, t, j] = f * c[j] + i * g
                    c[j] = cs[k, b, t, j]
                    hs[k, b, t, j] = o * math.tanh(c[j])
                    h[j] = hs[k, b, t, j]
                    acts[k, b, t, j] = i
                    acts[k, b, t, H + j] = f
                    acts[k, b, t, 2 * H + j] = g
                    acts[k, b, t, 3 * H + j] = o


@numba.njit(cache=True, nogil=True)
def backward(
    dhs: np.ndarray, w_hh: np.ndarray, h0: np.ndarray, c0: np.ndarray,
    hs: np.ndarray, cs: np.ndarray, acts: np.ndarray,
    dxg: np.ndarray, dw_hh: np.ndarray, dh0: np.ndarray, dc0: np.ndarray,
) -> None:  # fmt: skip
    """The gradients of the loss with respect to xg, w_hh, h0 and c0 from its gradient with
    respect to every step's h (dhs), written in place (dw_hh, dh0, dc0 accumulated)."""
    K, B, T, G = dxg.shape
    H = G // 4
    dh_next = np.zeros(H)
    dc_next = np.zeros(H)
    dg = np.empty(G)
    for k in range(K):
        for b in range(B):
            dh_next[:] = 0.0
            dc_next[:] = 0.0
            for t in range(T - 1, -1, -1):
                for j in range(H):
                    dh = dhs[k, b, t, j] + dh_next[j]
                    i = np.float64(acts[k, b, t, j])
                    f = np.float64(acts[k, b, t, H + j])
                    g = np.float64(acts[k, b, t, 2 * H + j])
                    o = np.float64(acts[k, b, t, 3 * H + j])
                    tc = math.tanh(np.float64(cs[k, b, t, j]))
                    c_prev = c0[k, j] if t == 0 else cs[k, b, t - 1, j]
                    dc = dc_next[j] + dh * o * (1.0 - tc * tc)
                    dc_next[j] = dc * f
                    dg[j] = dc * g * i * (1.0 - i)
                    dg[H + j] = dc * c_prev * f * (1.0 - f)
                    dg[2 * H + j] = dc * i * (1.0 - g * g)
                    dg[3 * H + j] = dh * tc * o * (1.0 - o)
                for r in range(G):
                    dxg[k, b, t, r] = dg[r]
                for m in range(H):
                    prev = h0[k, m] if t == 0 else hs[k, b, t - 1, m]
                    s = 0.0
                    for r in range(G):
                        s += np.float64(w_hh[k, r, m]) * dg[r]
                        dw_hh[k, r, m] += dg[r] * prev
                    dh_next[m] = s
            for j in range(H):
                dh0[k, j] += dh_next[j]
                dc0[k, j] += dc_next[j]
