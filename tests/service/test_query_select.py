"""The selection rules of ``GET /v1/queries`` (spectator.service.labels.query_select), on
hand-made member views: the return and pair scores, the greedy diverse pick, the candidate
pairs (bounded, never a self-pair or a compared pair), the random pairs and the hedged
strategy's draws."""

from __future__ import annotations

import numpy as np
import pytest

from spectator.service.labels.query_select import (
    ENUMERATED_PAIRS,
    PAIR_PARTNERS,
    candidate_pairs,
    descriptors,
    draw_others,
    draw_pairs,
    hedged_split,
    interleave,
    pair_scores,
    pick_episodes,
    pick_pairs,
    random_pairs,
    return_scores,
    similarity,
)

NONE = np.zeros((0, 2), np.int64)


def test_return_scores_are_the_members_std() -> None:
    returns = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 2.0]], np.float32)
    np.testing.assert_allclose(return_scores(returns), [0.0, 1.0])
    assert return_scores(returns[:, :1]).tolist() == [0.0, 0.0]  # one member: no spread


def test_pair_scores_are_high_only_where_members_order_the_pair_differently() -> None:
    returns = np.array(
        [
            [0.0, 0.0, 0.0, 0.0],  # 0
            [5.0, 5.0, 5.0, 5.0],  # 1: every member says 1 ≻ 0
            [5.0, -5.0, 5.0, -5.0],  # 2: members split on 2 against 0, by wide margins
            [0.01, -0.01, 0.01, -0.01],  # 3: split, but 3 is 0 to every member
        ],
        np.float32,
    )
    scores = pair_scores(returns, np.array([[0, 1], [0, 2], [0, 3], [1, 0]], np.int64))
    agree, split, tied, swapped = scores.tolist()
    assert split > 0.4 and agree < 0.05 and tied < 0.01
    assert swapped == pytest.approx(agree)  # the order of a and b does not matter
    scaled = pair_scores(returns * 1000, np.array([[0, 2]], np.int64))
    assert scaled[0] == pytest.approx(split, rel=1e-5)  # in the pool's units, not the task's
    assert pair_scores(returns[:, :1], np.array([[0, 2]], np.int64)).tolist() == [0.0]


def test_similarity_is_one_for_copies_and_small_for_a_typical_pair() -> None:
    rng = np.random.default_rng(0)
    returns = rng.normal(size=(200, 3)).astype(np.float32)
    hidden = rng.normal(size=(200, 6)).astype(np.float32)
    hidden[1], returns[1] = hidden[0], returns[0]
    d = descriptors(returns, hidden)
    assert d.shape == (200, 9)
    np.testing.assert_allclose(d.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose(d.std(0), 1, atol=1e-9)
    s = similarity(d, 0)
    assert s[0] == s[1] == 1.0 and np.median(s[2:]) < 0.05
    constant = descriptors(np.ones((4, 2), np.float32), np.zeros((4, 0), np.float32))
    assert not constant.any()  # nothing tells them apart: all alike


def test_the_pick_passes_over_copies_while_anything_else_is_left() -> None:
    scores = np.array([1.0, 1.0, 0.6, 0.2], np.float32)
    returns = np.array([[0.0], [0.0], [3.0], [-3.0]], np.float32)  # 0 and 1: copies
    d = descriptors(returns, np.zeros((4, 0), np.float32))
    assert pick_episodes(scores, d, 2) == [0, 2]
    assert pick_episodes(scores, d, 4) == [0, 2, 3, 1]  # the copy last, worth 0 beside 0
    assert pick_episodes(scores, d, 10) == [0, 2, 3, 1]
    assert pick_episodes(scores, d, 1) == [0]  # ties: the earlier candidate
    far = descriptors(np.array([[0.0], [9.0], [3.0], [-3.0]], np.float32), np.zeros((4, 0)))
    assert pick_episodes(scores, far, 2) == [0, 1]  # apart: the scores decide


def test_pair_picks_use_each_episode_once_and_pass_over_copied_pairs() -> None:
    returns = np.array([[0.0], [0.0], [4.0], [4.0], [-4.0], [9.0]], np.float32)
    d = descriptors(returns, np.zeros((6, 0), np.float32))  # 0 = 1 and 2 = 3 as episodes
    pairs = np.array([[0, 2], [1, 3], [0, 1], [4, 5], [2, 4]], np.int64)
    scores = np.array([1.0, 0.99, 0.9, 0.5, 0.95], np.float32)
    picked = pick_pairs(pairs, scores, d, 3)
    # (1, 3) copies (0, 2); (2, 4) and (0, 1) reuse an episode; (4, 5) is new.
    assert picked == [0, 3, 1]
    used = [int(e) for k in picked[:2] for e in pairs[k]]
    assert len(used) == len(set(used))
    assert pick_pairs(np.array([[2, 2]], np.int64), np.ones(1, np.float32), d, 1) == []


@pytest.mark.parametrize("m", [2, 5, 9, 10, 300])
def test_candidate_pairs_are_bounded_and_never_self_or_compared(m: int) -> None:
    rng = np.random.default_rng(m)
    compared = np.array([[1, 0], [0, min(2, m - 1)]], np.int64)
    pairs = candidate_pairs(m, compared, rng)
    assert pairs.shape[1] == 2 and len(pairs) <= m * PAIR_PARTNERS
    assert (pairs[:, 0] < pairs[:, 1]).all() and ((pairs >= 0) & (pairs < m)).all()
    codes = {(int(a), int(b)) for a, b in pairs}
    assert len(codes) == len(pairs) and not codes & {(0, 1), (0, 2)}
    if m - 1 <= PAIR_PARTNERS:  # every open pair
        assert len(pairs) == m * (m - 1) // 2 - len({(0, 1), (0, min(2, m - 1))})
    else:  # each episode is drawn into some pair
        assert set(pairs.ravel().tolist()) == set(range(m))
    again = candidate_pairs(m, compared, np.random.default_rng(m))
    assert np.array_equal(pairs, again)
    assert len(candidate_pairs(1, NONE, rng)) == 0


@pytest.mark.parametrize("m", [6, 300])  # enumerated, and drawn by rejection
def test_random_pairs_are_uniform_disjoint_and_never_compared(m: int) -> None:
    assert (m * (m - 1) // 2 <= ENUMERATED_PAIRS) == (m == 6)
    compared = np.array([[0, 1], [3, 2]], np.int64)
    counts: dict[tuple[int, int], int] = {}
    for seed in range(300):
        drawn = random_pairs(m, compared, 2, np.random.default_rng(seed))
        assert len(drawn) == 2
        flat = [e for pair in drawn for e in pair]
        assert len(flat) == len(set(flat))
        for x, y in drawn:
            key = (min(x, y), max(x, y))
            assert x != y and key not in {(0, 1), (2, 3)}
            counts[key] = counts.get(key, 0) + 1
    if m == 6:  # the 13 open pairs, each drawn about as often (first draws are uniform)
        assert len(counts) == 13 and min(counts.values()) > 0.3 * max(counts.values())
    assert random_pairs(m, compared, 2, np.random.default_rng(1)) == random_pairs(
        m, compared, 2, np.random.default_rng(1)
    )
    assert random_pairs(1, NONE, 3, np.random.default_rng(0)) == []
    assert len(random_pairs(4, NONE, 10, np.random.default_rng(0))) == 2


def test_hedged_splits_n_and_draws_only_what_was_not_picked() -> None:
    assert [hedged_split(n) for n in (1, 2, 5, 10)] == [(1, 0), (1, 1), (3, 2), (5, 5)]
    picked = [3, 7, 1]
    drawn = draw_others(10, picked, 4, np.random.default_rng(0))
    assert len(drawn) == len(set(drawn)) == 4 and not set(drawn) & set(picked)
    assert set(drawn) <= set(range(10))
    assert draw_others(10, picked, 4, np.random.default_rng(0)) == drawn  # by its seed
    assert sorted(draw_others(5, [0, 1], 9, np.random.default_rng(1))) == [2, 3, 4]  # the rest
    assert draw_others(5, [0, 1], 0, np.random.default_rng(1)) == []
    # uniform: over many seeds each candidate left is drawn about as often
    counts = np.zeros(10)
    for seed in range(2000):
        counts[draw_others(10, picked, 2, np.random.default_rng(seed))] += 1
    assert counts[picked].sum() == 0
    left = counts[[i for i in range(10) if i not in picked]]
    assert left.min() > 0.8 * left.mean() and left.max() < 1.2 * left.mean()


def test_hedged_pairs_share_no_episode_and_proposals_alternate() -> None:
    rng = np.random.default_rng(2)
    pairs = candidate_pairs(30, NONE, rng)
    first = pairs[0]
    other = next(i for i, p in enumerate(pairs) if not set(p.tolist()) & set(first.tolist()))
    picked = [0, other]  # as pick_pairs leaves them: no episode in both
    drawn = draw_pairs(pairs, picked, 6, np.random.default_rng(3))
    assert len(drawn) == 6 and not set(drawn) & set(picked)
    episodes = [int(e) for i in picked + drawn for e in pairs[i]]
    assert len(episodes) == len(set(episodes))  # no episode in two proposals
    assert draw_pairs(pairs, picked, 6, np.random.default_rng(3)) == drawn
    assert draw_pairs(pairs, picked, 0, np.random.default_rng(3)) == []
    assert interleave([1, 2, 3], [9, 8]) == [1, 9, 2, 8, 3]
    assert interleave([1], [9, 8, 7]) == [1, 9, 8, 7]
    assert interleave([], []) == []
