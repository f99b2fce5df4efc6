"""The built-in environments by gymnasium id: ``gymnasium.make("spectator/Key-v0")``."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from spectator.tasks import GYM_IDS, make_env


def test_every_task_with_an_environment_has_an_id() -> None:
    assert GYM_IDS == {
        "timer": "spectator/Timer-v0",
        "moving": "spectator/Moving-v0",
        "key": "spectator/Key-v0",
        "charger": "spectator/Charger-v0",
        "lunar_lander": "spectator/LunarLander-v0",
    }


@pytest.mark.parametrize("name", ["timer", "moving", "key", "charger"])
def test_make_by_id_gives_the_task_environment(name: str) -> None:
    by_id = gym.make(GYM_IDS[name])
    direct = make_env(name)
    check_env(by_id.unwrapped)
    first, _ = by_id.reset(seed=3)
    second, _ = direct.reset(seed=3)
    np.testing.assert_array_equal(first, second)
    for action in (0, 1, 2, 3, 1):
        a, reward_a, *_ = by_id.step(action)
        b, reward_b, *_ = direct.step(action)
        np.testing.assert_array_equal(a, b)
        assert reward_a == reward_b


def test_keyword_arguments_pass_through() -> None:
    with_hidden = gym.make("spectator/Key-v0", append_hidden=True)
    rewardless = gym.make("spectator/Key-v0", oracle_reward=False)
    assert with_hidden.observation_space.shape[0] > rewardless.observation_space.shape[0]


def test_the_module_prefix_registers_the_ids_in_a_fresh_interpreter() -> None:
    code = (
        "import gymnasium as gym; "
        "env = gym.make('spectator.tasks:spectator/Charger-v0'); "
        "print(env.reset(seed=0)[0].shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "(2,)"
