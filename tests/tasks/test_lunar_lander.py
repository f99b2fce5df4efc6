"""The Lunar Lander oracle on hand-built states (Early et al. 2022, appendix E.1)
and the off-screen-only episodes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
import pytest
from gymnasium.envs.box2d import lunar_lander as gym_lunar

from spectator.tasks import LunarLanderOracle, make_lunar_lander_env
from spectator.tasks.lunar_lander import r_hover, r_no_contact, r_pad, r_shaping


def s(x: float = 0.0, y: float = 0.0, vx: float = 0.0, vy: float = 0.0, angle: float = 0.0,
      spin: float = 0.0, left: float = 0.0, right: float = 0.0) -> np.ndarray:  # fmt: skip
    # float64, so that an edge written as -0.2 is exactly -0.2 (oracles compare in float64).
    return np.array([x, y, vx, vy, angle, spin, left, right], dtype=np.float64)


# gymnasium's demo pilot, untyped upstream.
heuristic = cast(Callable[[Any, np.ndarray], np.ndarray], gym_lunar.heuristic)

ON_PAD = s(x=0.05, left=1, right=1)
HOVERING = s(y=1.0)  # in the hover zone, legs up, still


@pytest.mark.parametrize(
    ("state", "expected"),
    [
        (s(x=0.1, left=1, right=1), 1.0),
        (s(x=-0.2, left=1, right=1), 1.0),  # the pad's edges count
        (s(x=0.2, left=1, right=1), 1.0),
        (s(x=0.25, left=1, right=1), 0.0),
        (s(x=0.0, left=1, right=0), 0.0),  # both legs needed
        (s(x=0.0), 0.0),
    ],
)
def test_r_pad(state: np.ndarray, expected: float) -> None:
    assert r_pad(state) == expected


def test_r_no_contact_and_r_hover() -> None:
    assert r_no_contact(s()) == 1.0 and r_no_contact(s(left=1)) == 0.0
    assert r_hover(s(x=0.5, y=1.25)) == 1.0 and r_hover(s(x=-0.5, y=0.75)) == 1.0
    assert r_hover(s(y=0.74)) == 0.0 and r_hover(s(x=0.51, y=1.0)) == 0.0


def test_r_shaping_by_hand() -> None:
    assert r_shaping(s(), 0.0) == pytest.approx(0.2)  # nothing to pay for: 0.1 · 2
    assert r_shaping(s(), 1.0) == pytest.approx(0.1)  # 1 below the target
    # distance 0.5, speed 1.0, |angle| 0.1, |spin| 0.05: 0.1 · (2 − 1.65)
    state = s(x=0.3, y=0.4, vx=0.6, vy=0.8, angle=0.1, spin=-0.05)
    assert r_shaping(state, 0.0) == pytest.approx(0.035, abs=1e-6)
    assert r_shaping(s(x=2.0, vx=1.0), 0.0) == 0.0  # never negative


def test_pad_counter_caps_at_50_and_the_reward_switches_phase_there() -> None:
    trace = LunarLanderOracle().run(np.stack([ON_PAD] * 60))
    np.testing.assert_array_equal(trace.hidden[:, 0], np.minimum(np.arange(1, 61), 50))
    landing = 1.0 + r_shaping(ON_PAD, 0.0)  # R_pad + R_shaping(s, 0)
    hovering_phase = 0.0 + 0.0 + r_shaping(ON_PAD, 1.0)  # legs down, not in the zone
    np.testing.assert_allclose(trace.rewards[:49], landing)
    # The 50th step on the pad (t = 49, h = 50) is already paid by the second phase.
    np.testing.assert_allclose(trace.rewards[49:], hovering_phase)
    assert landing == pytest.approx(1.0 + 0.1 * (2 - 0.05))
    assert hovering_phase == pytest.approx(0.1 * (2 - np.hypot(0.05, 1.0)))


def test_hovering_pays_only_after_the_pad_phase() -> None:
    states = np.stack(
        [HOVERING] * 5 + [ON_PAD] * 30 + [HOVERING] * 5 + [ON_PAD] * 20 + [HOVERING] * 3
    )
    trace = LunarLanderOracle().run(states)
    # Off the pad the counter holds: 30, then 50 after the second visit (20 more).
    assert trace.hidden[39, 0] == 30 and trace.hidden[59, 0] == 50
    np.testing.assert_allclose(trace.rewards[:5], 0.1)  # R_pad 0 + 0.1 · (2 − 1)
    np.testing.assert_allclose(trace.rewards[35:40], 0.1)
    np.testing.assert_allclose(trace.rewards[-3:], 2.2)  # no contact 1 + hover 1 + 0.1 · 2


def test_wrong_state_length_names_the_features() -> None:
    with pytest.raises(ValueError, match="angular_velocity"):
        r_pad(np.zeros(3))


# --- the environment ----------------------------------------------------------------------


def _run(
    policy: Callable[[Any, np.ndarray], np.ndarray], seed: int
) -> tuple[int, bool, bool, list[Any]]:
    env = make_lunar_lander_env()
    obs, _ = env.reset(seed=seed)
    infos = []
    for t in range(1, 1001):
        obs, reward, terminated, truncated, info = env.step(policy(env, obs))
        assert reward == 0.0  # rewardless: the oracle pays
        infos.append((obs, info, cast(Any, env.unwrapped).lander.awake))
        if terminated or truncated:
            return t, terminated, truncated, infos
    raise AssertionError("no episode end within 1000 steps")


def test_landing_and_resting_do_not_end_the_episode() -> None:
    steps, terminated, truncated, infos = _run(lambda env, o: heuristic(env, o), seed=0)
    assert (steps, terminated, truncated) == (500, False, True)
    assert any(not awake for *_, awake in infos)  # gymnasium would have ended it here


def test_crashing_does_not_end_the_episode() -> None:
    steps, terminated, _, infos = _run(lambda env, o: np.array([-1.0, 1.0], np.float32), seed=1)
    assert any(info["crashed"] for _, info, _ in infos)
    assert (steps, terminated) == (500, False)


def test_leaving_the_screen_ends_the_episode() -> None:
    def steer_right(env: Any, obs: np.ndarray) -> np.ndarray:
        shifted = obs.copy()
        shifted[0] -= 2.0  # the heuristic flies to x = 0; make it fly to x = 2
        shifted[1] -= 1.0
        return heuristic(env, shifted)

    steps, terminated, truncated, infos = _run(steer_right, seed=2)
    assert terminated and not truncated and steps < 500
    assert abs(infos[-1][0][0]) > 1.0 and all(abs(o[0]) <= 1.0 for o, *_ in infos[:-1])


def test_lunar_env_passes_check_env(strict_check_env: Callable[[Any], None]) -> None:
    strict_check_env(make_lunar_lander_env())
