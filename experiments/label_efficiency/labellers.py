"""Noisy oracle labellers for the label-efficiency study: one per label kind.

Each labeller answers from the bags' true returns, with noise drawn from a generator seeded by
the study seed and the episode (or pair) asked about, so the same question gets the same
answer in whatever order it is asked (a queried run and a random run that both ask about
episode 17 get the same label).

- **Returns** (:class:`ReturnLabeller`): the paper's label noise (Early et al. 2022, §4.4,
  ``experiments/label_noise.py``), a fraction of the labels permuted. Asked one at a time, a
  permutation becomes: with probability ``flip`` (default 0.1) the label is the true return of
  another pool episode drawn uniformly, else the episode's own.
- **Preferences** (:class:`PreferenceLabeller`): a noisy Bradley–Terry labeller. a ≻ b with
  probability σ((R_a − R_b) / β), β = ``temperature`` × the pool's return std (default 0.1),
  a tie when the returns are equal.
- **Ratings** (:class:`RatingLabeller`): good / neutral / bad from the pool's return tertiles,
  each threshold moved by Gaussian noise of ``threshold_noise`` × the return std (default
  0.1) for each rating (a labeller whose standard drifts), then the return compared with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spectator.training.label_forms import Preferences, Ratings

__all__ = ["FLIP", "PreferenceLabeller", "RatingLabeller", "ReturnLabeller"]

F32 = NDArray[np.float32]
I64 = NDArray[np.int64]
#: The return labeller's noise: the fraction of its labels that are another episode's return.
FLIP = 0.1


def _rng(seed: int, kind: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([seed, kind, *keys])


@dataclass(frozen=True)
class ReturnLabeller:
    """Return labels of pool episodes, a fraction ``flip`` of them another episode's return."""

    returns: F32
    seed: int
    flip: float = FLIP

    def __call__(self, episodes: I64) -> F32:
        out = np.empty(len(episodes), np.float32)
        for i, e in enumerate(episodes):
            rng = _rng(self.seed, 1, int(e))
            source = int(rng.integers(len(self.returns))) if rng.random() < self.flip else int(e)
            out[i] = self.returns[source]
        return out


@dataclass(frozen=True)
class PreferenceLabeller:
    """Bradley–Terry preferences between pool episodes at β = ``temperature`` × return std."""

    returns: F32
    seed: int
    temperature: float = 0.1

    @property
    def beta(self) -> float:
        return float(self.temperature * self.returns.std())

    def __call__(self, a: I64, b: I64) -> Preferences:
        outcome = np.empty(len(a), np.float32)
        beta = max(self.beta, 1e-9)
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            gap = float(self.returns[x] - self.returns[y])
            if gap == 0.0:
                outcome[i] = 0.5
                continue
            # One judgement per pair, whichever way round it is asked: drawn for the pair
            # in index order (lo, hi), P(lo ≻ hi) = σ((R_lo − R_hi) / β).
            lo, hi = sorted((int(x), int(y)))
            u = _rng(self.seed, 2, lo, hi).random()
            z = float(self.returns[lo] - self.returns[hi]) / beta
            lo_wins = u < 0.5 * (1.0 + np.tanh(0.5 * z))  # σ(z), without overflow
            outcome[i] = float(lo_wins == (int(x) == lo))
        return Preferences.of(a, b, outcome)

    def error_rate(self, a: I64, b: I64) -> float:
        """The fraction of the untied pairs labelled against their true order."""
        p = self(a, b)
        gap = self.returns[a] - self.returns[b]
        untied = gap != 0
        if not untied.any():
            return 0.0
        return float(np.mean((gap[untied] > 0) != (p.outcome[untied] == 1.0)))


@dataclass(frozen=True)
class RatingLabeller:
    """Three-level ratings (0 bad, 1 neutral, 2 good) against noisy return tertiles."""

    returns: F32
    seed: int
    threshold_noise: float = 0.1
    levels: int = 3

    @property
    def thresholds(self) -> F32:
        q = np.quantile(self.returns, np.arange(1, self.levels) / self.levels)
        return np.asarray(q, np.float32)

    def __call__(self, episodes: I64) -> Ratings:
        base, sd = self.thresholds, float(self.returns.std())
        level = np.empty(len(episodes), np.int64)
        for i, e in enumerate(episodes):
            noise = _rng(self.seed, 3, int(e)).normal(0.0, self.threshold_noise * sd, len(base))
            level[i] = int(np.sum(self.returns[e] > np.sort(base + noise)))
        return Ratings.of(episodes, level)

    def error_rate(self, episodes: I64) -> float:
        """The fraction of ratings that differ from the noiseless tertile rating."""
        clean = np.sum(self.returns[episodes][:, None] > self.thresholds[None, :], axis=1)
        return float(np.mean(clean != self(episodes).level))
