"""The ``OracleReward`` wrapper: reward timing, the appended hidden state, its bounds."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from spectator.tasks import (
    KeyOracle,
    NavigationEnv,
    OracleReward,
    TimerOracle,
    make_env,
    make_oracle,
)

ENV_TASKS = ["timer", "moving", "key", "charger", "lunar_lander"]


def test_reward_is_the_oracle_on_the_state_the_action_was_taken_from() -> None:
    env = OracleReward(NavigationEnv(), TimerOracle(), append_hidden=True)
    obs, info = env.reset(seed=4)
    states, rewards, hiddens = [obs[:2]], [], []
    np.testing.assert_array_equal(obs[2:], [0.0])  # [s_0 ; h_0]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        rewards.append(reward)
        hiddens.append(obs[2:])
        np.testing.assert_array_equal(obs[2:], info["oracle_hidden"])  # [s_{t+1} ; h_{t+1}]
        states.append(obs[:2])
        done = terminated or truncated
    trace = TimerOracle().run(np.array(states[:-1]))  # s_0..s_99: the last state is never paid
    np.testing.assert_array_equal(rewards, trace.rewards)
    np.testing.assert_array_equal(np.array(hiddens)[:, 0], trace.hidden[:, 0])
    assert len(rewards) == 100


def test_key_then_treasure_pays_through_the_wrapper() -> None:
    env = OracleReward(NavigationEnv(noise_std=0.0), KeyOracle())
    env.reset(seed=0, options={"position": [0.5, 0.45]})
    # down, down (key at y = 0.25), then up ×5 to y = 0.75 (treasure), then stay.
    plan = [3, 3, 4, 4, 4, 4, 4, 0, 0]
    rewards = [env.step(a)[1] for a in plan]
    # Each step pays for the state it starts from: y = 0.45, 0.35, 0.25 (key), ..., 0.65, 0.75.
    assert rewards == [0.0] * 7 + [1.0, 1.0]
    assert env.hidden[0] == 1.0


def test_without_append_hidden_the_observation_is_unchanged() -> None:
    env = make_env("charger", append_hidden=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,) and env.observation_space == NavigationEnv().observation_space


@pytest.mark.parametrize("task", ENV_TASKS)
def test_appended_hidden_stays_inside_the_observation_space(task: str) -> None:
    env = make_env(task, append_hidden=True)
    oracle = make_oracle(task)
    assert env.observation_space.shape == (oracle.obs_dim + oracle.hidden_size,)
    obs, _ = env.reset(seed=1)
    for _ in range(120):
        assert env.observation_space.contains(obs), obs
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()


@pytest.mark.parametrize("task", ENV_TASKS)
@pytest.mark.parametrize("append_hidden", [False, True])
def test_wrapped_envs_pass_check_env(
    task: str, append_hidden: bool, strict_check_env: Callable[[Any], None]
) -> None:
    strict_check_env(make_env(task, append_hidden=append_hidden))


def test_mismatched_env_and_oracle_are_refused() -> None:
    with pytest.raises(
        ValueError, match=r"lunar_lander oracle scores observations of shape \(8,\)"
    ):
        OracleReward(NavigationEnv(), make_oracle("lunar_lander"))
    env = OracleReward(NavigationEnv(), TimerOracle())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
