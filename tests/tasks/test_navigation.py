"""The rewardless 2D navigation environment: dynamics, spawn, episode length, API checks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from spectator.tasks import SPAWN_BOXES, NavigationEnv, nav_transition, sample_spawn


@pytest.mark.parametrize(
    ("action", "expected"),
    [(0, (0.5, 0.5)), (1, (0.4, 0.5)), (2, (0.6, 0.5)), (3, (0.5, 0.4)), (4, (0.5, 0.6))],
)
def test_actions_move_by_0_1_in_their_direction(action: int, expected: tuple[float, float]) -> None:
    new = nav_transition(np.array([0.5, 0.5], np.float32), action, np.zeros(2))
    np.testing.assert_allclose(new, expected, atol=1e-6)
    assert new.dtype == np.float32


def test_noise_is_added_to_the_motion_and_the_result_clipped() -> None:
    moved = nav_transition(np.array([0.5, 0.5], np.float32), 2, np.array([0.01, -0.02]))
    np.testing.assert_allclose(moved, [0.61, 0.48], atol=1e-6)
    clipped = nav_transition(
        np.array([[0.95, 0.05]], np.float32), np.array([2]), np.array([[0.0, -0.1]])
    )
    np.testing.assert_array_equal(clipped, [[1.0, 0.0]])


def test_noise_has_std_0_02_per_axis_for_every_action_no_op_included() -> None:
    env = NavigationEnv()
    env.reset(seed=0, options={"position": [0.5, 0.5]})
    steps = []
    for _ in range(2000):
        env.reset(options={"position": [0.5, 0.5]})
        obs, *_ = env.step(0)
        steps.append(obs - 0.5)
    d = np.array(steps)
    assert np.abs(d.mean(axis=0)).max() < 0.002
    np.testing.assert_allclose(d.std(axis=0), [0.02, 0.02], rtol=0.08)


def test_spawn_is_in_one_of_the_two_boxes_with_probability_one_half(
    rng: np.random.Generator,
) -> None:
    starts = sample_spawn(rng, 4000)
    left = SPAWN_BOXES[0].contains_batch(starts)
    right = SPAWN_BOXES[1].contains_batch(starts)
    assert (left ^ right).all()
    assert 0.46 < left.mean() < 0.54
    assert starts.dtype == np.float32


def test_an_episode_is_100_steps_rewardless_then_truncated() -> None:
    env = NavigationEnv()
    env.reset(seed=3)
    for t in range(1, 101):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert reward == 0.0 and not terminated
        assert truncated == (t == 100)
        assert env.observation_space.contains(obs)


def test_same_seed_same_episode() -> None:
    def episode(seed: int) -> np.ndarray:
        env = NavigationEnv()
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in [0, 1, 2, 3, 4] * 4:
            out.append(env.step(a)[0])
        return np.array(out)

    np.testing.assert_array_equal(episode(7), episode(7))
    assert not np.array_equal(episode(7), episode(8))


def test_bad_actions_and_start_positions_are_refused() -> None:
    env = NavigationEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected an integer in 0\.\.4"):
        env.step(5)
    with pytest.raises(ValueError, match="position"):
        env.reset(options={"position": [1.5, 0.5]})


def test_nav_env_passes_check_env(strict_check_env: Callable[[Any], None]) -> None:
    strict_check_env(NavigationEnv())
