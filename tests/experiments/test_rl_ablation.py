"""experiments.rl.ablation: each swap replaces exactly one half of a learnt source, step
for step."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from experiments.rl.ablation import Swap, ablation_table, main
from experiments.rl.experiment import RLRunSpec, make_reward_env, run_experiment
from spectator.client.wire import Observe
from spectator.tasks.registry import make_env


@pytest.fixture
def charger_checkpoint(nav_checkpoint: Callable[[str], Path]) -> Path:
    return nav_checkpoint("charger")


def _episode(env: gym.Env[Any, Any], actions: list[int]) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=5)
    observations, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        observations.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards)


def _spec(
    tmp_path: Path, checkpoint: Path, swap: Swap | None, observe: Observe = "htc"
) -> RLRunSpec:
    return RLRunSpec(
        task="charger", reward="csc", seed=0, out=tmp_path / "abl", via="local",
        observe=observe, checkpoint=checkpoint, swap=swap, episodes=1,
    )  # fmt: skip


def test_each_swap_takes_one_half_from_the_oracle(tmp_path: Path, charger_checkpoint: Path) -> None:
    # Actions that go down into the charging zone, wait, then up towards the treasure.
    actions = [int(a) for a in np.random.default_rng(1).integers(5, size=100)]
    learnt_obs, learnt_r = _episode(
        make_reward_env(_spec(tmp_path, charger_checkpoint, None)), actions
    )
    oracle_obs, oracle_r = _episode(make_env("charger", append_hidden=True), actions)
    assert not np.allclose(learnt_r, oracle_r)  # an untrained model pays something else

    obs, rewards = _episode(
        make_reward_env(_spec(tmp_path, charger_checkpoint, "oracle-reward")), actions
    )
    np.testing.assert_array_equal(obs, learnt_obs)  # the model's state...
    np.testing.assert_allclose(rewards, oracle_r)  # ...with the oracle's reward, same step

    env = make_reward_env(_spec(tmp_path, charger_checkpoint, "oracle-state"))
    obs, rewards = _episode(env, actions)
    np.testing.assert_allclose(obs, oracle_obs)  # [x, y, charge], as the oracle agent sees
    np.testing.assert_array_equal(rewards, learnt_r)  # ...with the model's reward
    assert env.observation_space.shape == (3,)
    assert env.observation_space.contains(obs[-1])


def test_a_swap_needs_a_learnt_reward_in_process(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="in-process"):
        RLRunSpec(task="charger", reward="oracle", seed=0, out=tmp_path, swap="oracle-state")
    with pytest.raises(ValueError, match="in-process"):
        RLRunSpec(
            task="charger", reward="csc", seed=0, out=tmp_path, via="http", swap="oracle-state"
        )
    with pytest.raises(ValueError, match="unknown swap"):
        RLRunSpec(task="charger", reward="csc", seed=0, out=tmp_path, swap="oracle")  # type: ignore[arg-type]


def test_ablation_runs_go_to_their_own_source_and_into_the_table(
    tmp_path: Path, charger_checkpoint: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = _spec(tmp_path, charger_checkpoint, "oracle-reward")
    summary = run_experiment(spec)
    assert spec.directory == tmp_path / "abl" / "charger" / "csc-htc-local-oracle-reward" / "s00"
    assert summary["source"] == "csc-htc-local-oracle-reward"
    # The table puts it beside the oracle agent's seeds (from the main RL runs).
    runs = tmp_path / "rl"
    for seed, value in enumerate([40.0] * 5):
        run = runs / "charger" / "oracle" / f"s{seed:02d}"
        run.mkdir(parents=True)
        rows = "".join(f"{e},100,{100 * (e + 1)},{value},{value},0.0\n" for e in range(50))
        (run / "episodes.csv").write_text(
            "episode,length,env_steps,oracle_return,agent_return,seconds\n" + rows
        )
        (run / "summary.json").write_text(json.dumps({"final_oracle_return": value}))
    table = ablation_table(tmp_path / "abl", runs)
    assert "| charger | oracle + hidden state | 40.0, 40.0, 40.0, 40.0, 40.0 |" in table
    assert "oracle's reward, model's state" in table
    main(["--report", "--out", str(tmp_path / "abl"), "--runs", str(runs)])
    assert "oracle's reward, model's state" in capsys.readouterr().out
    # Learnt runs kept in a root of their own take the oracle agent from the baseline root.
    assert "oracle's reward" not in ablation_table(tmp_path / "abl", tmp_path / "elsewhere")
    beside = ablation_table(tmp_path / "abl", tmp_path / "elsewhere", baseline=runs)
    assert "| charger | oracle + hidden state | 40.0, 40.0, 40.0, 40.0, 40.0 |" in beside


@pytest.mark.slow
def test_a_finished_ablation_run_with_other_settings_is_refused(
    tmp_path: Path, charger_checkpoint: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_experiment(_spec(tmp_path, charger_checkpoint, "oracle-reward"))
    args = ["--swap", "oracle-reward", "--observe", "htc", "--checkpoint", str(charger_checkpoint)]
    args += ["--seeds", "1", "--jobs", "1", "--out", str(tmp_path / "abl")]
    main([*args, "--episodes", "1"])
    assert "finished already, skipped" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--episodes", "2"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "episodes: 1 there, 2 here" in err and "own --out" in err
