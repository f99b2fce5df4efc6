"""CartPole "left, then right" (experiments/own_task): the oracle's state machine, the wrapper,
the scripted collector, and that the reward really depends on history."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from experiments.own_task.env import LEFT, RIGHT, HiddenReward, LeftThenRightOracle, make_env
from experiments.own_task.policy import Episode, collect


def _states(xs: list[float]) -> np.ndarray:
    s = np.zeros((len(xs), 4))
    s[:, 0] = xs
    return s


def test_bonus_is_paid_only_after_the_left_visit() -> None:
    oracle = LeftThenRightOracle()
    left, mid, right = LEFT - 0.1, 0.5 * (LEFT + RIGHT), RIGHT + 0.1
    trace = oracle.run(_states([mid, right, mid, left, mid, right, right + 0.5, mid, right]))
    np.testing.assert_array_equal(trace.rewards, [1, 1, 1, 1, 1, 2, 2, 1, 2])
    np.testing.assert_array_equal(trace.hidden[:, 0], [0, 0, 0, 1, 1, 1, 1, 1, 1])


def test_thresholds_are_strict_and_the_bit_never_clears() -> None:
    oracle = LeftThenRightOracle()
    h = oracle.reset()
    h, r = oracle.step(h, [LEFT, 0, 0, 0])  # exactly at the threshold: not a visit
    assert (float(h[0]), r) == (0.0, 1.0)
    h, _ = oracle.step(h, [-2.0, 0, 0, 0])
    h, r = oracle.step(h, [RIGHT, 0, 0, 0])  # exactly at RIGHT: no bonus
    assert (float(h[0]), r) == (1.0, 1.0)
    for x in (0.0, 1.0, -0.2, 2.0):
        h, r = oracle.step(h, [x, 0, 0, 0])
        assert float(h[0]) == 1.0
    assert r == 2.0


def test_step_batch_equals_step(rng: np.random.Generator) -> None:
    oracle = LeftThenRightOracle()
    states = rng.uniform(-1.5, 1.5, size=(7, 30, 4))
    batch = oracle.run_batch(states)
    for b in range(7):
        one = oracle.run(states[b])
        np.testing.assert_array_equal(batch.rewards[b], one.rewards)
        np.testing.assert_array_equal(batch.hidden[b], one.hidden)


@pytest.mark.filterwarnings("ignore:.*(infinity|different from the unwrapped).*")
@pytest.mark.parametrize("append_hidden", [False, True])
def test_wrapper_passes_check_env(append_hidden: bool) -> None:
    env = make_env(append_hidden=append_hidden)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == ((5,) if append_hidden else (4,))


def test_appended_hidden_bit_and_reward_follow_the_oracle() -> None:
    env = make_env(append_hidden=True)
    plain = make_env(append_hidden=False)
    obs, _ = env.reset(seed=3)
    obs_plain, _ = plain.reset(seed=3)
    np.testing.assert_array_equal(obs[:4], obs_plain)
    assert obs[4] == 0.0
    oracle, h = LeftThenRightOracle(), np.zeros(1)
    for _ in range(200):  # always push left: the cart leaves the track on the left
        h, expected = oracle.step(h, obs[:4])
        obs, reward, terminated, truncated, info = env.step(0)
        assert reward == expected
        assert obs[4] == h[0] == info["oracle_hidden"][0]
        if terminated or truncated:
            break
    assert terminated


def test_wrapper_rejects_a_foreign_observation_space() -> None:
    import gymnasium as gym

    with pytest.raises(ValueError, match="oracle scores"):
        HiddenReward(gym.make("Acrobot-v1"))


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return collect(60, seed=7)


def test_collector_shapes_and_timing(episodes: list[Episode]) -> None:
    oracle = LeftThenRightOracle()
    for obs, rewards, ret in episodes:
        assert obs.dtype == np.float32 and obs.ndim == 2 and obs.shape[1] == 4
        assert rewards.shape == (obs.shape[0],) and 1 <= obs.shape[0] <= 500
        assert ret == pytest.approx(rewards.sum())
        # r_t is the oracle's reward for s_t: re-scoring the observations gives it back.
        np.testing.assert_array_equal(oracle.run(obs).rewards, rewards)


def test_collector_is_deterministic_by_seed(episodes: list[Episode]) -> None:
    again = collect(3, seed=7)
    other = collect(3, seed=8)
    for (a, ra, _), (b, rb, _) in zip(again, episodes[:3], strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ra, rb)
    assert any(len(a[0]) != len(o[0]) or not np.array_equal(a[0][-1], o[0][-1])
               for a, o in zip(again, other, strict=True))  # fmt: skip


def test_returns_vary_and_some_episodes_earn_the_bonus(episodes: list[Episode]) -> None:
    returns = np.array([e[2] for e in episodes])
    bonus = returns - np.array([len(e[1]) for e in episodes])
    assert 0.2 < (bonus > 0).mean() < 0.8
    assert returns.std() > 50


def test_best_memoryless_predictor_is_clearly_worse_than_the_oracle(
    episodes: list[Episode],
) -> None:
    """The reward depends on x (and the bit) only; the best predictor from the current state
    alone is the mean reward per x bin (split by the sign of x_dot, which a memoryless agent
    also sees), fitted in-sample, which flatters it. The oracle is exact."""
    obs = np.concatenate([e[0] for e in episodes])
    rewards = np.concatenate([e[1] for e in episodes])
    bins = np.digitize(obs[:, 0], np.linspace(-2.4, 2.4, 97)) * 2 + (obs[:, 1] > 0)
    sums = np.bincount(bins, weights=rewards)
    counts = np.bincount(bins)
    predicted = (sums / np.maximum(counts, 1))[bins]
    right = obs[:, 0] > RIGHT
    memoryless_mse = float(((predicted - rewards)[right] ** 2).mean())
    oracle = LeftThenRightOracle()
    oracle_mse = np.mean([((oracle.run(o).rewards - r) ** 2).mean() for o, r, _ in episodes])
    assert oracle_mse == 0.0
    assert right.mean() > 0.1  # the right of the track is visited often ...
    assert memoryless_mse > 0.15  # ... and there the bonus is a near coin flip given x


def test_baseline_evaluation_scores_by_the_true_reward() -> None:
    from experiments.own_task.baselines import evaluate, variant_name

    class AlwaysLeft:
        def predict(self, obs: np.ndarray, deterministic: bool = False) -> tuple[int, None]:
            assert obs.shape == (5,)
            return 0, None

    result = evaluate(AlwaysLeft(), hidden=True, seed=0, episodes=3)
    assert result["returns"] == [float(n) for n in result["lengths"]]  # never right: no bonus
    assert result["bonus_fraction"] == 0.0
    assert variant_name("ppo", False, 100_000) == "ppo_nohidden_100k"
