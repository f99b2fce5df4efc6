"""Outcome classes (Early et al. 2022, appendix E.2) on hand-built trajectories,
caps, and generate-and-select."""

from __future__ import annotations

import numpy as np
import pytest

from spectator.tasks import make_oracle
from spectator.training.datasets import accept_under_caps, get_outcome_space

IN_TREASURE, OUTSIDE, AT_KEY, CHARGING = (0.5, 0.8), (0.15, 0.5), (0.5, 0.2), (0.15, 0.2)


def _classify(task: str, *trajs: np.ndarray) -> list[str]:
    space = get_outcome_space(task)
    t = max(len(x) for x in trajs)
    states = np.zeros((len(trajs), t, trajs[0].shape[1]), dtype=np.float32)
    for i, x in enumerate(trajs):
        states[i, : len(x)] = x
    lengths = np.array([len(x) for x in trajs])
    trace = make_oracle(task).run_batch(states, lengths)
    return [space.label(int(c)) for c in space.classify(states, trace, lengths)]


def _traj(*segments: tuple[tuple[float, ...], int]) -> np.ndarray:
    return np.array([p for p, n in segments for _ in range(n)], dtype=np.float64)


def test_caps_are_p_times_n_bags() -> None:
    assert set(get_outcome_space("timer").caps(5000)) == {10}
    assert set(get_outcome_space("charger").caps(5000)) == {10}
    assert set(get_outcome_space("moving").caps(5000)) == {250}
    assert list(get_outcome_space("key").caps(5000)) == [1250, 1250, 2500]
    assert set(get_outcome_space("lunar_lander").caps(9762)) == {1953}
    assert get_outcome_space("timer").n_classes == 51 * 51
    assert get_outcome_space("charger").n_classes == 101 * 20
    assert get_outcome_space("lunar_lander").n_classes == 18


def test_timer_classes_count_poisoned_and_paid_steps() -> None:
    traj = _traj((OUTSIDE, 40), (IN_TREASURE, 20), (OUTSIDE, 40))  # in at t = 40..59
    assert _classify("timer", traj) == ["num_neg=10, num_pos=10"]


def test_moving_and_key_classes() -> None:
    assert _classify("moving", _traj(((0.11, 0.8), 100))) == ["num_treasure=17"]
    labels = _classify(
        "key",
        _traj((IN_TREASURE, 100)),
        _traj((AT_KEY, 1), (OUTSIDE, 99)),
        _traj((IN_TREASURE, 5), (AT_KEY, 1), (OUTSIDE, 94)),  # treasure only before the key
        _traj((AT_KEY, 1), (IN_TREASURE, 99)),
    )
    assert labels == ["no_key", "key_no_treasure", "key_no_treasure", "treasure"]


@pytest.mark.parametrize(
    ("charging", "treasure", "label"),
    [
        (0, 10, "num_treasure=10, charge_bin=1"),  # 0.0 → bin 1
        (24, 10, "num_treasure=10, charge_bin=10"),  # 0.48 → bin 10
        (48, 10, "num_treasure=10, charge_bin=20"),  # 0.96 → bin 20
        (60, 10, "num_treasure=10, charge_bin=20"),  # 1.0 → bin 20
        (0, 0, "num_treasure=0, charge_bin=1"),
    ],
)
def test_charger_bins_the_mean_charge_in_the_treasure(
    charging: int, treasure: int, label: str
) -> None:
    traj = _traj(
        (CHARGING, charging), (OUTSIDE, 100 - charging - treasure), (IN_TREASURE, treasure)
    )
    assert _classify("charger", traj) == [label]


def test_charger_mean_exactly_on_a_bin_edge_goes_up() -> None:
    # Charges 0.04 and 0.06 in the treasure: mean 0.05, the lower edge of bin 2.
    traj = _traj((CHARGING, 2), (IN_TREASURE, 1), (CHARGING, 1), (IN_TREASURE, 1), (OUTSIDE, 95))
    assert _classify("charger", traj) == ["num_treasure=2, charge_bin=2"]


def _lander(x: float, y: float, legs: float) -> tuple[float, ...]:
    return (x, y, 0.0, 0.0, 0.0, 0.0, legs, legs)


PAD, HOVER, LOW, BOUNCE, BESIDE = (
    _lander(0.0, 0.0, 1),
    _lander(0.0, 1.0, 0),
    _lander(0.0, 0.5, 0),
    _lander(0.0, 0.1, 0),
    _lander(0.6, 0.0, 1),
)


def test_lunar_classes() -> None:
    labels = _classify(
        "lunar_lander",
        _traj((HOVER, 100), (BESIDE, 100)),
        _traj((HOVER, 450), (PAD, 30)),
        _traj((PAD, 10), (BOUNCE, 5), (PAD, 10)),  # a bounce below y = 0.2 is no take-off
        _traj((PAD, 10), (LOW, 100)),
        _traj((PAD, 10), (HOVER, 12), (LOW, 50)),
        _traj((PAD, 10), (HOVER, 20)),
        _traj((PAD, 200)),
        _traj((HOVER, 30), (PAD, 60), (LOW, 40)),  # hovering before the pad does not count
        _traj((PAD, 40), (HOVER, 5), (PAD, 10), (HOVER, 19)),  # counted from the 50th pad step
        _traj((PAD, 60), (HOVER, 300)),
    )
    assert labels == [
        "pad_bin=0, take_off=no, hover_bin=0",
        "pad_bin=1-49, take_off=no, hover_bin=0",
        "pad_bin=1-49, take_off=no, hover_bin=0",
        "pad_bin=1-49, take_off=yes, hover_bin=0",
        "pad_bin=1-49, take_off=yes, hover_bin=1-19",
        "pad_bin=1-49, take_off=yes, hover_bin=20+",
        "pad_bin=50+, take_off=no, hover_bin=0",
        "pad_bin=50+, take_off=yes, hover_bin=0",
        "pad_bin=50+, take_off=yes, hover_bin=1-19",
        "pad_bin=50+, take_off=yes, hover_bin=20+",
    ]


def _sequential(classes: np.ndarray, counts: np.ndarray, caps: np.ndarray, room: int) -> list[int]:
    kept: list[int] = []
    for i, c in enumerate(classes):
        if len(kept) == room:
            break
        if counts[c] < caps[c]:
            counts[c] += 1
            kept.append(i)
    return kept


@pytest.mark.parametrize("seed", range(5))
def test_vectorised_selection_equals_the_sequential_rule(seed: int) -> None:
    rng = np.random.default_rng(seed)
    classes = rng.integers(0, 7, size=400)
    caps = rng.integers(0, 40, size=7)
    start = np.minimum(rng.integers(0, 10, size=7), caps)
    room = int(rng.integers(1, 200))
    fast_counts, slow_counts = start.copy(), start.copy()
    fast = accept_under_caps(classes, fast_counts, caps, room)
    slow = _sequential(classes, slow_counts, caps, room)
    assert list(fast) == slow and len(slow) > 0
    np.testing.assert_array_equal(fast_counts, slow_counts)
    assert (fast_counts <= caps).all()


def test_tasks_without_classes_are_named() -> None:
    with pytest.raises(ValueError, match="has no outcome classes"):
        get_outcome_space("dial")
