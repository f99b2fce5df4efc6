"""The walkthrough's task (experiments/own_task/fetch.py): Frozen Lake "fetch the key", its
collector, the agents' evaluation and the memoryless baseline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from experiments.own_task.agent import evaluate
from experiments.own_task.collect import ScriptedPolicy, collect, run_episode
from experiments.own_task.fetch import (
    BEST_RETURN,
    FetchOracle,
    base_env,
    fetch_return,
    fetch_rewards,
    make_env,
)
from experiments.own_task.report import main
from experiments.own_task.served import memoryless_mse

LEFT, DOWN, RIGHT, UP = 0, 1, 2, 3


def _squares(*cells: tuple[int, int]) -> np.ndarray:
    return np.array(cells, dtype=np.float32) / 3


def test_home_pays_only_after_the_key() -> None:
    obs = _squares((0, 0), (0, 1), (0, 0), (0, 1), (0, 2), (0, 3), (0, 2), (0, 1), (0, 0), (0, 0))
    np.testing.assert_array_equal(fetch_rewards(obs), [0, 0, 0, 0, 0, 0, 0, 0, 1, 1])
    assert fetch_return(obs) == 2.0
    assert fetch_return(obs[:0]) == 0.0


def test_the_oracle_agrees_with_the_label_function_on_collected_episodes() -> None:
    oracle = FetchOracle()
    episodes = list(collect(60, seed=3))
    assert {e.plan for e in episodes} == {"fetch", "stay", "random"}
    assert any(e.ret > 0 for e in episodes) and any(e.ret == 0 for e in episodes)
    for e in episodes:
        np.testing.assert_array_equal(oracle.run(e.observations).rewards, e.rewards)
        assert fetch_return(e.observations) == e.ret
    batch_h, batch_r = oracle.step_batch(np.zeros((3, 1)), _squares((0, 3), (0, 0), (1, 2)))
    np.testing.assert_array_equal(batch_h[:, 0], [1, 0, 0])
    np.testing.assert_array_equal(batch_r, [0, 0, 0])


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_the_environment_observes_the_position_and_pays_the_state_acted_in() -> None:
    check_env(base_env(), skip_render_check=True)
    env = make_env(append_hidden=True)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, 0])
    rewards, seen = [], []
    for action in [RIGHT, RIGHT, RIGHT, LEFT, LEFT, LEFT, LEFT, LEFT]:
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        seen.append(obs.copy())
        assert not (terminated or truncated)
    # acting in the key square sets the bit the next observation shows
    np.testing.assert_allclose(seen[2], [0, 1, 0])
    np.testing.assert_allclose(seen[3], [0, 2 / 3, 1])
    # s_6 is home (reached by the 6th step) and is paid when acted in, by the 7th step
    assert rewards == [0, 0, 0, 0, 0, 0, 1, 1]


class _Agent:
    """An SB3-like agent: ``predict(obs) -> (action, None)``."""

    def __init__(self, use_bit: bool) -> None:
        self.use_bit = use_bit

    def predict(self, obs: np.ndarray, deterministic: bool = False) -> tuple[int, None]:
        row, col = (round(float(v) * 3) for v in obs[:2])
        turn = col == 3 or (self.use_bit and float(obs[2]) > 0.5)  # the bit shows a step late
        return (UP if row > 0 else LEFT if turn else RIGHT), None


def test_an_agent_needs_the_bit_to_earn_the_best_return() -> None:
    with_bit = evaluate(_Agent(True), "oracle-h", seed=0, episodes=3)
    assert with_bit["returns"] == [BEST_RETURN] * 3
    assert with_bit["lengths"] == [100] * 3
    # without the bit it turns at the key, then heads for the key again: it never gets home
    without = evaluate(_Agent(False), "oracle", seed=0, episodes=2)
    assert without["mean_return"] == 0.0


def test_a_noiseless_fetch_plan_earns_the_best_return_less_its_wait() -> None:
    rng = np.random.default_rng(0)
    policy = ScriptedPolicy(rng)
    policy.plan, policy.eps, policy.wait = "fetch", 0.0, 5
    episode = run_episode(base_env(), policy, seed=0)
    assert episode.ret == BEST_RETURN - 5
    assert episode.plan == "fetch" and len(episode.observations) == 100


def test_the_memoryless_baseline_is_the_per_square_mean() -> None:
    home, step = _squares((0, 0)), _squares((0, 1))
    observations = [np.concatenate([home, home]), np.concatenate([home, step])]
    rewards = [np.array([1.0, 1.0]), np.array([0.0, 0.0])]
    # home: rewards 1, 1, 0 (mean 2/3); (0, 1): 0. Errors: 1/9, 1/9, 4/9, 0 over 4 steps
    assert memoryless_mse(observations, rewards) == pytest.approx((1 / 9 + 1 / 9 + 4 / 9) / 4)


def _summary(reward: str, seed: int, ret: float) -> dict[str, object]:
    return {
        "reward": reward, "seed": seed, "mean_return": ret, "greedy_mean_return": ret + 1,
        "best_return": BEST_RETURN, "env_steps_per_s": 1000.0, "machine": "Measured here",
    }  # fmt: skip


def test_the_report_writes_every_section_from_the_runs(tmp_path: Path) -> None:
    runs = tmp_path / "lake"
    for reward, returns in {"oracle-h": [92, 90], "oracle": [30, 20], "served": [91, 85]}.items():
        for seed, ret in enumerate(returns):
            path = runs / "rl" / reward / f"s{seed:02d}" / "summary.json"
            path.parent.mkdir(parents=True)
            path.write_text(json.dumps(_summary(reward, seed, ret)))
    score = {
        "episodes": 1000, "reward_mse": 1e-4, "memoryless_reward_mse": 0.2,
        "ratio_to_memoryless": 5e-4, "return_mse": 0.01, "return_variance": 1000.0,
    }  # fmt: skip
    (runs / "score-v1.json").write_text(json.dumps(score))
    pages = {}
    for name in ("doc", "benchmarks", "readme"):
        pages[name] = tmp_path / f"{name}.md"
    sections = ["own-task-train", "own-task-labels", "own-task-rl", "own-task-retrain"]
    pages["doc"].write_text("".join(f"<!-- BEGIN {s} -->\n<!-- END {s} -->\n" for s in sections))
    pages["readme"].write_text(
        "# R\n<!-- BEGIN own-task-summary -->\n<!-- END own-task-summary -->\n"
    )
    main([
        "--runs", str(runs), "--doc", str(pages["doc"]), "--benchmarks", str(pages["benchmarks"]),
        "--readme", str(pages["readme"]),
    ])  # fmt: skip
    doc = pages["doc"].read_text()
    assert (
        "| served `lake-csc` v1, its h appended | 2 | 88.0 ± 3.0 | 89.0 ± 3.0 | 85.0–91.0 | 0.97 |"
        in doc
    )
    assert "served ≥ 0.9 × true bit: 0.97 (met)" in doc and "88.0 against 25.0" in doc
    assert "Not run yet: `python -m benchmarks.own_task_labels`" in doc  # no labels.json
    assert "Measured here" in doc
    assert "own_task_rl" in pages["benchmarks"].read_text()
    readme = pages["readme"].read_text()
    assert "| PPO on the served reward, true return | 88.0 |" in readme
