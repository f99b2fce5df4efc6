"""Choosing what to label next (``GET /v1/queries``): the scores, the candidate pairs and a
greedy pick that keeps the proposals apart. Pure numpy; no I/O.

The inputs are an ensemble's view of M candidate episodes
(:meth:`~spectator.service.served_model.ServedModel.member_views`): each member's predicted
return, ``returns`` (M, K), and the mean over the episode's steps of each member's hidden
state, ``hidden`` (M, K·H).

- **Scores.** An episode's (a return or a rating to ask for) is :func:`return_scores`, the
  members' std of its return; a pair's is :func:`pair_scores`, the members' std of the
  Bradley–Terry probability that a ≻ b.
- **Diversity.** Each episode gets a descriptor (:func:`descriptors`): its K·H mean hidden
  values and K member returns, each standardised over the candidates. The similarity of two
  episodes is ``exp(-‖d_i − d_j‖² / (2 · SIMILARITY_SCALE² · dim))`` (:func:`similarity`),
  SIMILARITY_SCALE = 0.5: 1 for copies, e^-1/2 ≈ 0.61 for episodes half a standard deviation
  apart in every dimension, e^-4 ≈ 0.02 for two as far apart as a typical pair (whose squared
  distance is 2·dim for standardised descriptors). :func:`pick_episodes` picks greedily: at
  each step the candidate of the highest ``score × (1 − s)``, s its similarity to the most
  similar episode already picked (ties: the higher score, then the earlier candidate), so a
  copy of a picked episode is worth nothing while any other candidate is left.
  :func:`pick_pairs` does the same for pairs, a pair's similarity to a picked one being the
  product of its episodes' similarities to that pair's, matched up the closer way round, and
  never proposes an episode twice.
- **Hedged.** ``strategy=hedged`` takes :func:`hedged_split`'s ``n − n // 2`` proposals by
  the greedy pick above and draws the other ``n // 2`` uniformly among the candidates left
  (:func:`draw_others`, :func:`draw_pairs`), proposed in turn (:func:`interleave`), so any
  first few of them are half and half: a hedge for members that have learnt little (those
  stalled on a plateau disagree about nothing that matters). Whether it beats the pick alone
  depends on the task: the label-efficiency study measures both
  (docs/guide/label-efficiency.md, "Other rules tried for return labels").
- **Pairs.** :func:`candidate_pairs` pairs each of the M episodes with
  :data:`PAIR_PARTNERS` partners drawn among them (all pairs when that is as many), at most
  M · PAIR_PARTNERS pairs, never O(M²); :func:`random_pairs` draws uniformly among the pairs
  not yet compared, without enumerating them either (unless there are at most
  :data:`ENUMERATED_PAIRS`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ENUMERATED_PAIRS",
    "PAIR_PARTNERS",
    "SIMILARITY_SCALE",
    "candidate_pairs",
    "descriptors",
    "draw_others",
    "draw_pairs",
    "hedged_split",
    "interleave",
    "pair_scores",
    "pick_episodes",
    "pick_pairs",
    "random_pairs",
    "return_scores",
    "similarity",
]

F32 = NDArray[np.float32]
I64 = NDArray[np.int64]

#: Partners drawn for each candidate episode of a preference query: with M candidates, at
#: most M · PAIR_PARTNERS candidate pairs are scored (16,000 for M = 2,000).
PAIR_PARTNERS = 8
#: The descriptor distance, in standard deviations per dimension, over which the similarity
#: of two episodes falls to e^-1/2 (``GET /v1/queries``' diversity). Chosen on random
#: ensembles' views of random episodes: at 1.0 the typical pair is 0.4 similar and the picks
#: reach down to the middle of the scores; at 0.5 (0.04) they stay among the top few, copies
#: and close neighbours of a pick still held back.
SIMILARITY_SCALE = 0.5
#: Below this many possible pairs, :func:`random_pairs` enumerates them all.
ENUMERATED_PAIRS = 20_000


def return_scores(returns: F32) -> F32:
    """The members' std (ddof 1; 0 for one member) of each episode's return, (M,), from
    ``returns`` (M, K): what ``POST /v1/rewards`` answers as ``return_std``."""
    if returns.shape[1] < 2:
        return np.zeros(returns.shape[0], np.float32)
    std: F32 = returns.std(axis=1, ddof=1).astype(np.float32)
    return std


def pair_scores(returns: F32, pairs: I64) -> F32:
    """The members' disagreement about which episode of each pair (a, b) is better, (P,).

    Member k's probability that a ≻ b is ``σ((R_k(a) − R_k(b)) / s)``, s the std over the
    candidates of the ensemble's mean return (the pool's return scale, so the score does
    not depend on the task's units); the score is the std of these K probabilities (ddof 1).
    It is the members' disagreement on what the label will say: high only where members
    order the pair differently by margins that matter on the pool's scale, and near 0 for
    pairs they agree on and for near-identical pairs (every member says about ½), which a
    relative spread of the differences, or the fraction of members preferring a, would rank
    among the highest.
    """
    if len(pairs) == 0 or returns.shape[1] < 2:
        return np.zeros(len(pairs), np.float32)
    spread = float(returns.mean(axis=1).std())
    scale = spread if np.isfinite(spread) and spread > 1e-12 else 1.0
    diff = (returns[pairs[:, 0]] - returns[pairs[:, 1]]).astype(np.float64) / scale  # P,K
    p = 1.0 / (1.0 + np.exp(-np.clip(diff, -60.0, 60.0)))
    std: F32 = p.std(axis=1, ddof=1).astype(np.float32)
    return std


def descriptors(returns: F32, hidden: F32) -> NDArray[np.float64]:
    """Each episode's descriptor, (M, K·H + K): its mean hidden values and member returns,
    each column standardised over the M candidates (a constant column stays 0)."""
    d = np.concatenate([hidden, returns], axis=1).astype(np.float64)
    if len(d) == 0:
        return d
    sd = d.std(axis=0)
    z: NDArray[np.float64] = (d - d.mean(axis=0)) / np.where(sd > 1e-9, sd, 1.0)
    return z


def similarity(d: NDArray[np.float64], i: int) -> NDArray[np.float64]:
    """The similarity of every episode to episode ``i``, (M,), in (0, 1]."""
    dim = max(d.shape[1], 1)
    distance = ((d - d[i]) ** 2).sum(axis=1)
    return np.asarray(np.exp(-distance / (2.0 * SIMILARITY_SCALE**2 * dim)))


def _best(value: NDArray[np.float64], scores: F32, alive: NDArray[np.bool_]) -> int:
    """The alive index of the highest value; ties: the higher score, then the lower index."""
    v = np.where(alive, value, -np.inf)
    tied = np.flatnonzero(alive & (v >= v.max()))
    return int(tied[np.argmax(scores[tied])])


def pick_episodes(scores: F32, d: NDArray[np.float64], n: int) -> list[int]:
    """Up to ``n`` candidates, greedily by ``score × (1 − similarity to the nearest pick)``,
    in the order picked."""
    alive = np.ones(len(scores), bool)
    near = np.zeros(len(scores), np.float64)
    picked: list[int] = []
    while len(picked) < n and alive.any():
        best = _best(scores * (1.0 - near), scores, alive)
        picked.append(best)
        alive[best] = False
        near = np.maximum(near, similarity(d, best))
    return picked


def pick_pairs(pairs: I64, scores: F32, d: NDArray[np.float64], n: int) -> list[int]:
    """Up to ``n`` of the candidate ``pairs`` (P, 2), greedily as :func:`pick_episodes`
    does, no episode in two of them; the indices into ``pairs``, in the order picked."""
    a, b = pairs[:, 0], pairs[:, 1]
    alive = a != b
    near = np.zeros(len(pairs), np.float64)
    picked: list[int] = []
    while len(picked) < n and alive.any():
        best = _best(scores * (1.0 - near), scores, alive)
        picked.append(best)
        x, y = int(a[best]), int(b[best])
        sx, sy = similarity(d, x), similarity(d, y)
        near = np.maximum(near, np.maximum(sx[a] * sy[b], sy[a] * sx[b]))
        alive &= (a != x) & (a != y) & (b != x) & (b != y)
    return picked


def hedged_split(n: int) -> tuple[int, int]:
    """``strategy=hedged``'s ``n`` proposals: how many by disagreement (``n − n // 2``) and how
    many drawn at random (``n // 2``)."""
    return n - n // 2, n // 2


def draw_others(m: int, picked: list[int], k: int, rng: np.random.Generator) -> list[int]:
    """Up to ``k`` of candidates 0 … m − 1 not in ``picked``, drawn uniformly without
    replacement, in the order drawn."""
    rest = np.setdiff1d(np.arange(m, dtype=np.int64), np.asarray(picked, np.int64))
    if k < 1 or len(rest) == 0:
        return []
    return [int(i) for i in rng.choice(rest, size=min(k, len(rest)), replace=False)]


def draw_pairs(pairs: I64, picked: list[int], k: int, rng: np.random.Generator) -> list[int]:
    """Up to ``k`` of the candidate ``pairs`` (P, 2) not in ``picked``, drawn uniformly (a
    random order, kept greedily) among those sharing no episode with a picked pair or with a
    pair drawn before; indices into ``pairs``, in the order drawn."""
    used = {int(e) for i in picked for e in pairs[i]}
    taken = set(picked)
    out: list[int] = []
    if k < 1:
        return out
    for i in rng.permutation(len(pairs)).tolist():
        a, b = int(pairs[i, 0]), int(pairs[i, 1])
        if i in taken or a in used or b in used:
            continue
        out.append(i)
        used.update((a, b))
        if len(out) == k:
            break
    return out


def interleave(first: list[int], second: list[int]) -> list[int]:
    """``first[0], second[0], first[1], second[1], …``, the longer one's rest at the end."""
    out: list[int] = []
    for i in range(max(len(first), len(second))):
        out += first[i : i + 1] + second[i : i + 1]
    return out


def _codes(pairs: I64, m: int) -> I64:
    """Each unordered pair as one integer, ``lower · m + higher``."""
    return np.minimum(pairs[:, 0], pairs[:, 1]) * m + np.maximum(pairs[:, 0], pairs[:, 1])


def candidate_pairs(
    m: int, compared: I64, rng: np.random.Generator, partners: int = PAIR_PARTNERS
) -> I64:
    """Candidate pairs (P, 2) among episodes 0 … m − 1, ``a < b``, none of ``compared``
    (pairs of indices, either order), sorted: every pair when each episode has at most
    ``partners`` others, else each episode with ``partners`` partners drawn uniformly (with
    repetition, so a few fewer), P ≤ m · partners."""
    if m < 2:
        return np.zeros((0, 2), np.int64)
    if m - 1 <= partners:
        i, j = np.triu_indices(m, k=1)
        pairs = np.stack([i, j], axis=1).astype(np.int64)
    else:
        anchor = np.repeat(np.arange(m, dtype=np.int64), partners)
        other = rng.integers(0, m - 1, size=m * partners, dtype=np.int64)
        other += other >= anchor  # never the anchor itself
        pairs = np.stack([np.minimum(anchor, other), np.maximum(anchor, other)], axis=1)
    codes = np.unique(_codes(pairs, m))
    if len(compared):
        codes = codes[~np.isin(codes, _codes(compared, m))]
    return np.stack([codes // m, codes % m], axis=1).astype(np.int64)


def random_pairs(m: int, compared: I64, n: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Up to ``n`` pairs of episodes 0 … m − 1, drawn uniformly among the pairs not in
    ``compared`` whose episodes are in no pair drawn before (no episode twice)."""
    if m < 2 or n < 1:
        return []
    done = set(_codes(compared, m).tolist()) if len(compared) else set()
    used: set[int] = set()
    out: list[tuple[int, int]] = []
    if m * (m - 1) // 2 <= ENUMERATED_PAIRS:
        i, j = np.triu_indices(m, k=1)
        for k in rng.permutation(len(i)).tolist():
            x, y = int(i[k]), int(j[k])
            if x * m + y in done or x in used or y in used:
                continue
            out.append((x, y))
            used.update((x, y))
            if len(out) == n:
                break
        return out
    for _ in range(200 * n):  # far more than enough: most pairs are open
        x, y = (int(v) for v in rng.integers(0, m, size=2))
        lo, hi = min(x, y), max(x, y)
        if lo == hi or lo * m + hi in done or lo in used or hi in used:
            continue
        out.append((x, y))
        used.update((x, y))
        if len(out) == n:
            break
    return out
