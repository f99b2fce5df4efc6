"""Dataset generation: determinism by seed, caps, stored rewards equal to the oracles."""

from __future__ import annotations

import numpy as np
import pytest

from spectator.tasks import LunarLanderOracle, make_lunar_lander_env, make_oracle
from spectator.tasks.nav_layout import SPAWN_BOXES
from spectator.training.datasets import (
    REALISABLE_CLASSES,
    Dataset,
    LanderPlan,
    Leg,
    fly_episode,
    generate_dataset,
    generate_lunar_bags,
    generate_nav_bags,
    get_outcome_space,
    random_walks,
    sample_plan,
)
from spectator.training.datasets.nav_generation import GenerationError

# Small sizes: with caps of ceil(p · n), Timer and Charger keep at most one bag per cell.
SIZES = {"timer": 150, "moving": 200, "key": 200, "charger": 150}


def test_random_walks_follow_the_dynamics() -> None:
    walks = random_walks(np.random.default_rng(0), 500)
    assert walks.shape == (500, 100, 2) and walks.dtype == np.float32
    assert (
        SPAWN_BOXES[0].contains_batch(walks[:, 0]) | SPAWN_BOXES[1].contains_batch(walks[:, 0])
    ).all()
    step = np.abs(np.diff(walks.astype(np.float64), axis=1))
    moved = step.max(axis=-1)
    assert moved.max() < 0.2 and (walks >= 0).all() and (walks <= 1).all()
    assert 0.7 < (moved > 0.05).mean() < 0.85  # four of the five actions move (0.8 minus clipping)


@pytest.mark.parametrize("task", list(SIZES))
def test_nav_generation_respects_the_caps_and_is_seeded(task: str) -> None:
    n = SIZES[task]
    first = generate_nav_bags(task, n, np.random.default_rng(11))
    again = generate_nav_bags(task, n, np.random.default_rng(11))
    other = generate_nav_bags(task, n, np.random.default_rng(12))
    np.testing.assert_array_equal(first.observations, again.observations)
    np.testing.assert_array_equal(first.outcomes, again.outcomes)
    assert not np.array_equal(first.observations, other.observations)
    space = get_outcome_space(task)
    counts = np.bincount(first.outcomes, minlength=space.n_classes)
    assert counts.sum() == n and (counts <= space.caps(n)).all()
    assert (counts > 0).sum() >= (3 if task == "key" else 20)


@pytest.mark.parametrize("task", list(SIZES))
def test_stored_rewards_are_the_scalar_oracle_on_the_stored_states(task: str) -> None:
    bags = generate_nav_bags(task, SIZES[task], np.random.default_rng(2))
    oracle = make_oracle(task)
    for i in range(0, SIZES[task], 17):
        trace = oracle.run(bags.observations[i])
        np.testing.assert_array_equal(bags.rewards[i], trace.rewards.astype(np.float32))
        np.testing.assert_array_equal(bags.hidden[i], trace.hidden.astype(np.float32))
    space = get_outcome_space(task)
    reclassified = space.classify(
        bags.observations, make_oracle(task).run_batch(bags.observations), bags.lengths
    )
    np.testing.assert_array_equal(reclassified, bags.outcomes)


def test_key_dataset_has_the_quarter_quarter_half_split() -> None:
    bags = generate_nav_bags("key", 400, np.random.default_rng(0))
    np.testing.assert_array_equal(np.bincount(bags.outcomes, minlength=3), [100, 100, 200])


def test_generation_gives_up_with_a_clear_message() -> None:
    with pytest.raises(GenerationError, match="gave up on timer after"):
        generate_nav_bags(
            "timer", 5000, np.random.default_rng(0), batch_size=1024, max_rollouts=2048
        )


@pytest.mark.parametrize("task", ["toggle_switch", "push_switch", "dial"])
def test_toy_datasets_are_seeded(task: str) -> None:
    a, b = generate_dataset(task, 50, seed=1), generate_dataset(task, 50, seed=1)
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert a.metadata["class_histogram"] == {"all": 50}
    assert not np.array_equal(a.returns, generate_dataset(task, 50, seed=2).returns)


def test_toy_text_variant_changes_the_rewards_not_the_bags() -> None:
    data = generate_dataset("push_switch", 200, seed=4)
    text = generate_dataset("push_switch", 200, seed=4, text_variant=True)
    np.testing.assert_array_equal(data.observations, text.observations)
    on = np.arange(20)[None, :] < data.lengths[:, None]
    np.testing.assert_allclose(
        (data.rewards + text.rewards)[on], data.observations[..., 1][on], rtol=1e-6
    )
    assert text.metadata["generator"]["options"] == {"pays_when": "off"}
    with pytest.raises(ValueError, match="toy tasks only"):
        generate_dataset("key", 10, text_variant=True)


# --- Lunar Lander -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lunar() -> Dataset:
    return generate_dataset("lunar_lander", 27, seed=3)


@pytest.mark.slow
def test_lunar_generation_is_seeded_and_capped(lunar: Dataset) -> None:
    again = generate_lunar_bags(27, np.random.default_rng(3))
    np.testing.assert_array_equal(lunar.observations, again.observations)
    np.testing.assert_array_equal(lunar.outcomes, again.outcomes)
    counts = np.bincount(lunar.outcomes, minlength=18)
    assert (counts <= get_outcome_space("lunar_lander").caps(27)).all()  # 6 per class
    assert set(np.flatnonzero(counts)) <= set(REALISABLE_CLASSES)
    assert (counts > 0).sum() >= 6


def test_lunar_rewards_are_the_oracle_and_off_screen_states_are_not_in_bags(lunar: Dataset) -> None:
    oracle = LunarLanderOracle()
    for i in range(len(lunar)):
        obs, rewards = lunar.bag(i)
        np.testing.assert_allclose(rewards, oracle.run(obs).rewards, rtol=1e-6)
        assert (np.abs(obs[:, 0]) <= 1.0).all()
        assert lunar.lengths[i] == 500 or abs(obs[-1, 0]) > 0.9  # short bags end at the edge
    assert lunar.metadata["generator"]["env_id"] == "LunarLanderContinuous-v3"


def test_landing_plan_lands_on_the_pad_and_stays() -> None:
    env = make_lunar_lander_env()
    plan = LanderPlan(target_class=12, legs=(Leg("land", 0.0),), noise_std=0.0)
    states = fly_episode(env, plan, seed=0, rng=np.random.default_rng(0))
    trace = LunarLanderOracle().run(states)
    assert len(states) == 500 and trace.hidden[-1, 0] == 50  # 50+ steps on the pad
    hover_plan = LanderPlan(
        target_class=17,
        legs=(Leg("land", 0.0, until="pad_steps", count=60), Leg("hold", 0.0, 1.1)),
        noise_std=0.0,
    )
    states = fly_episode(env, hover_plan, seed=0, rng=np.random.default_rng(0))
    space = get_outcome_space("lunar_lander")
    cls = space.classify(
        states[None], LunarLanderOracle().run_batch(states[None]), np.array([len(states)])
    )
    assert space.label(int(cls[0])) == "pad_bin=50+, take_off=yes, hover_bin=20+"


@pytest.mark.parametrize("target", REALISABLE_CLASSES)
def test_every_realisable_class_has_a_plan(target: int) -> None:
    plan = sample_plan(np.random.default_rng(target), target)
    assert plan.target_class == target and plan.legs and 0 <= plan.noise_std <= 0.3
