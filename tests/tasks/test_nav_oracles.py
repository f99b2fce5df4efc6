"""The four 2D oracles on hand-built trajectories, worked out from Early et al. 2022, appendix E.1
and footnote 6."""

from __future__ import annotations

import numpy as np
import pytest

from spectator.tasks import ChargerOracle, KeyOracle, MovingOracle, TimerOracle

IN_TREASURE = (0.5, 0.8)
OUTSIDE = (0.15, 0.5)  # a spawn position, in no box
AT_KEY = (0.5, 0.2)
IN_CHARGE_ZONE = (0.15, 0.2)


def _traj(*segments: tuple[tuple[float, float], int]) -> np.ndarray:
    """States built from ``(point, repeats)`` segments, shape (T, 2)."""
    return np.array([p for p, n in segments for _ in range(n)], dtype=np.float64)


# --- Timer --------------------------------------------------------------------------------


def test_timer_pays_minus_one_up_to_step_49_and_plus_one_from_step_50() -> None:
    trace = TimerOracle().run(_traj((IN_TREASURE, 100)))
    # h_{t+1} = t + 1: the step at index 49 has h = 50 <= 50, still poisoned.
    assert trace.hidden[49, 0] == 50 and trace.rewards[49] == -1.0
    assert trace.hidden[50, 0] == 51 and trace.rewards[50] == 1.0
    np.testing.assert_array_equal(trace.rewards, [-1.0] * 50 + [1.0] * 50)
    assert trace.returns == 0.0


def test_timer_pays_nothing_outside_the_treasure_but_keeps_counting() -> None:
    trace = TimerOracle().run(_traj((OUTSIDE, 60), (IN_TREASURE, 5)))
    np.testing.assert_array_equal(trace.rewards, [0.0] * 60 + [1.0] * 5)
    np.testing.assert_array_equal(trace.hidden[:, 0], np.arange(1, 66))


@pytest.mark.parametrize(
    ("point", "inside"),
    [
        ((0.4, 0.7), True),  # corners are inside: the tests are <=
        ((0.6, 0.9), True),
        ((0.4, 0.9), True),
        ((0.399, 0.8), False),
        ((0.5, 0.901), False),
        ((0.601, 0.7), False),
    ],
)
def test_treasure_box_is_inclusive(point: tuple[float, float], inside: bool) -> None:
    _, reward = TimerOracle().step(np.array([60.0]), np.array(point))
    assert reward == (1.0 if inside else 0.0)


# --- Moving -------------------------------------------------------------------------------


def test_moving_treasure_bounces_at_0_and_0_8() -> None:
    trace = MovingOracle().run(_traj((OUTSIDE, 100)))
    left, velocity = trace.hidden[:, 0], trace.hidden[:, 1]
    # From 0.4 at −0.02 per step: 0 at t = 19, then back up to 0.8 at t = 59, down to 0 at t = 99.
    np.testing.assert_allclose(
        left[[0, 18, 19, 20, 58, 59, 60, 99]],
        [0.38, 0.02, 0.0, 0.02, 0.78, 0.8, 0.78, 0.0],
        atol=1e-12,
    )
    assert velocity[18] == -0.02 and velocity[19] == 0.02  # flipped on reaching 0
    assert velocity[58] == 0.02 and velocity[59] == -0.02  # flipped on reaching 0.8
    assert left.min() > -1e-9 and left.max() < 0.8 + 1e-9


def test_moving_pays_while_the_agent_is_under_the_moving_box() -> None:
    # x = 0.11 is covered while the left edge is in [−0.09, 0.11]: t = 14..24 and t = 94..99.
    trace = MovingOracle().run(_traj(((0.11, 0.8), 100)))
    expected = np.zeros(100)
    expected[14:25] = 1.0
    expected[94:] = 1.0
    np.testing.assert_array_equal(trace.rewards, expected)
    # The same x outside the treasure's rows is never paid.
    assert MovingOracle().run(_traj(((0.11, 0.6), 100))).returns == 0.0


def test_moving_bounce_has_a_tolerance_of_1e_4() -> None:
    oracle = MovingOracle()
    hidden, _ = oracle.step(np.array([0.02005, -0.02]), np.array(OUTSIDE))
    assert hidden[0] == pytest.approx(5e-5) and hidden[1] == 0.02  # within 1e-4 of 0: bounce
    hidden, _ = oracle.step(np.array([0.0202, -0.02]), np.array(OUTSIDE))
    assert hidden[1] == -0.02  # 2e-4 from 0: keeps going
    hidden, _ = oracle.step(np.array([0.77995, 0.02]), np.array(OUTSIDE))
    assert hidden[1] == -0.02  # within 1e-4 of 0.8: bounce


def test_moving_reward_uses_the_box_after_this_steps_move() -> None:
    # h_{t+1} = [0.38, −0.02]: x = 0.39 is covered, x = 0.59 (covered by the old box) is not.
    _, paid = MovingOracle().step(np.array([0.4, -0.02]), np.array([0.39, 0.8]))
    _, unpaid = MovingOracle().step(np.array([0.4, -0.02]), np.array([0.59, 0.8]))
    assert (paid, unpaid) == (1.0, 0.0)


# --- Key ----------------------------------------------------------------------------------


def test_key_pays_nothing_in_the_treasure_before_the_key_and_one_after() -> None:
    traj = _traj((IN_TREASURE, 3), (OUTSIDE, 2), (AT_KEY, 1), (OUTSIDE, 2), (IN_TREASURE, 3))
    trace = KeyOracle().run(traj)
    np.testing.assert_array_equal(trace.rewards, [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1])
    # The key is held from the very step on the key box (hidden updated first), and kept.
    np.testing.assert_array_equal(trace.hidden[:, 0], [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1])


@pytest.mark.parametrize("point", [(0.4, 0.1), (0.6, 0.3), (0.4, 0.3)])
def test_key_box_is_inclusive(point: tuple[float, float]) -> None:
    hidden, _ = KeyOracle().step(np.zeros(1), np.array(point))
    assert hidden[0] == 1.0


# --- Charger ------------------------------------------------------------------------------


def test_charger_reaches_full_charge_after_50_steps_and_stays_there() -> None:
    traj = _traj((IN_CHARGE_ZONE, 70), (IN_TREASURE, 3))
    trace = ChargerOracle().run(traj)
    np.testing.assert_allclose(trace.hidden[:49, 0], 0.02 * np.arange(1, 50), atol=1e-12)
    assert trace.hidden[49, 0] == 1.0  # the 50th step in the zone fills it
    assert (trace.hidden[49:, 0] == 1.0).all()  # capped, not 1.4 after 70 steps
    np.testing.assert_array_equal(trace.rewards[-3:], [1.0, 1.0, 1.0])
    assert trace.rewards[:70].sum() == 0.0


def test_charger_pays_the_charge_banked_so_far() -> None:
    trace = ChargerOracle().run(_traj((IN_CHARGE_ZONE, 10), (OUTSIDE, 5), (IN_TREASURE, 2)))
    np.testing.assert_allclose(trace.rewards[-2:], [0.2, 0.2], atol=1e-12)


@pytest.mark.parametrize(("y", "charges"), [(0.3, True), (0.0, True), (0.3001, False)])
def test_charge_zone_is_y_at_most_0_3(y: float, charges: bool) -> None:
    hidden, _ = ChargerOracle().step(np.zeros(1), np.array([0.9, y]))
    assert hidden[0] == (0.02 if charges else 0.0)
