"""RL runs: the oracle return logged, the run files, reproducibility and resuming."""

from __future__ import annotations

import csv
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from experiments.doc_sections import write_section
from experiments.rl.agents import DQNSettings
from experiments.rl.curves import (
    collect_runs,
    fell_back,
    final_stats,
    final_table,
    main,
    plot_task,
    ratio_table,
    seed_table,
    throughput_table,
    verdicts,
    with_baseline,
)
from experiments.rl.experiment import (
    FinishedRunConflictError,
    RLRunSpec,
    RunFinishedError,
    final_return,
    finished_run_conflicts,
    make_reward_env,
    read_episodes,
    run_experiment,
    standardised_env,
)
from experiments.rl.oracle_monitor import OracleReturnMonitor
from experiments.rl.rl_cli import RLUsageError, run_rl
from spectator.tasks.registry import make_env, make_oracle


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    # As a run does (run_experiment trains on one torch thread); two threads on a busy two-core
    # machine made a handful of SAC updates take seconds.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


ROOT = Path(__file__).resolve().parents[2]
# A small, quickly trained agent: the point is the plumbing, not the policy.
TINY = replace(DQNSettings(), net_arch=(16,), learning_starts=50, batch_size=16)


def _random_episode(task: str, append_hidden: bool, oracle_reward: bool = True) -> tuple:
    env = OracleReturnMonitor(
        make_env(task, oracle_reward=oracle_reward, append_hidden=append_hidden),
        make_oracle(task),
    )
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=7)
    states, rewards, done = [obs[:2].copy()], [], False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(int(rng.integers(5)))
        states.append(obs[:2].copy())
        rewards.append(float(reward))
        done = terminated or truncated
    return env, np.array(states), np.array(rewards)


@pytest.mark.parametrize("task", ["timer", "moving", "key", "charger"])
@pytest.mark.parametrize("append_hidden", [True, False])
def test_the_logged_oracle_return_is_the_oracles_sum_over_the_episode(
    task: str, append_hidden: bool
) -> None:
    env, states, rewards = _random_episode(task, append_hidden)
    (episode,) = env.episodes
    # The oracle scores s_0 … s_{T−1}: the state each action was taken in
    # (Early et al. 2022, appendix E.1).
    expected = make_oracle(task).run(states[:-1]).returns
    assert episode.length == 100 == len(rewards)
    assert episode.oracle_return == pytest.approx(float(expected), abs=1e-9)
    assert episode.agent_return == pytest.approx(rewards.sum(), abs=1e-9)
    assert episode.oracle_return == pytest.approx(episode.agent_return, abs=1e-9)


@pytest.mark.parametrize("task", ["key", "charger"])
def test_an_episode_records_where_it_ended(task: str) -> None:
    env, states, _ = _random_episode(task, append_hidden=True)
    (episode,) = env.episodes
    assert episode.end_state == tuple(float(v) for v in states[-1])
    trace = make_oracle(task).run(states[:-1])
    assert episode.end_hidden == pytest.approx(tuple(trace.hidden[-1]), abs=1e-12)
    if task == "charger":  # the charge banked: 0.02 a step in the zone, at most 1
        in_zone = int(np.sum(states[:-1, 1] <= 0.3))
        assert episode.end_hidden == pytest.approx((min(0.02 * in_zone, 1.0),))


def test_episode_files_written_before_the_end_fields_still_read(tmp_path: Path) -> None:
    (tmp_path / "episodes.csv").write_text(
        "episode,length,env_steps,oracle_return,agent_return,seconds\n0,100,100,1.5,1.25,0.5\n"
    )
    (episode,) = read_episodes(tmp_path)
    assert episode.oracle_return == 1.5 and episode.end_state == () == episode.end_hidden


def test_the_oracle_return_does_not_depend_on_the_agents_reward() -> None:
    # A rewardless env (the agent learns from 0): the monitor still scores with the oracle.
    env, states, rewards = _random_episode("charger", append_hidden=False, oracle_reward=False)
    (episode,) = env.episodes
    assert episode.agent_return == 0.0 == rewards.sum()
    assert episode.oracle_return == pytest.approx(
        float(make_oracle("charger").run(states[:-1]).returns)
    )


def test_the_monitor_refuses_an_observation_too_short_for_the_oracle() -> None:
    with pytest.raises(ValueError, match="first 8 observation features"):
        OracleReturnMonitor(make_env("key"), make_oracle("lunar_lander"))


def _spec(tmp_path: Path, **kw: object) -> RLRunSpec:
    base: dict[str, object] = {
        "task": "key", "reward": "oracle", "seed": 3, "out": tmp_path, "episodes": 3, "dqn": TINY
    }  # fmt: skip
    return RLRunSpec(**{**base, **kw})  # type: ignore[arg-type]


def _rows(directory: Path) -> list[dict[str, str]]:
    with (directory / "episodes.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(f)]


def test_a_run_writes_episodes_and_a_summary(tmp_path: Path) -> None:
    spec = _spec(tmp_path)
    summary = run_experiment(spec)
    assert spec.directory == tmp_path / "key" / "oracle" / "s03"
    episodes = read_episodes(spec.directory)
    assert [e.episode for e in episodes] == [0, 1, 2]
    assert all(len(e.end_state) == 2 and len(e.end_hidden) == 1 for e in episodes)
    assert [e.env_steps for e in episodes] == [100, 200, 300]
    on_disk = json.loads((spec.directory / "summary.json").read_text())
    assert on_disk == summary
    assert summary["final_oracle_return"] == pytest.approx(
        np.mean([e.oracle_return for e in episodes])
    )
    assert summary["settings"]["agent"] == "DoubleDQN"
    assert summary["env_steps"] == 300 and summary["torch_threads"] == 1


def test_a_run_is_reproducible(tmp_path: Path) -> None:
    # Timer: a random walk's return is rarely 0, so different seeds show.
    first = _spec(tmp_path / "a", task="timer")
    second = _spec(tmp_path / "b", task="timer")
    run_experiment(first)
    run_experiment(second)
    assert _rows(first.directory) == _rows(second.directory)
    assert _rows(first.directory) != _rows(_run(_spec(tmp_path / "c", task="timer", seed=4)))


def _run(spec: RLRunSpec) -> Path:
    run_experiment(spec)
    return spec.directory


def test_standardised_observations_change_what_the_agent_learns_from(tmp_path: Path) -> None:
    plain = _run(_spec(tmp_path / "a", task="timer"))
    spec = _spec(tmp_path / "b", task="timer", dqn=replace(TINY, normalize_obs=True))
    summary = run_experiment(spec)
    assert summary["settings"]["normalize_obs"] is True
    assert json.loads((plain / "summary.json").read_text())["settings"]["normalize_obs"] is False
    assert _rows(plain) != _rows(spec.directory)
    # The oracle still judges the raw episode: every return is a sum of Timer's ±1 payments.
    assert all(float(r["oracle_return"]).is_integer() for r in _rows(spec.directory))


def test_the_standardised_env_standardises_each_feature_and_keeps_rewards() -> None:
    env = standardised_env(make_env("timer", append_hidden=True))
    env.seed(0)
    env.action_space.seed(0)
    obs = [env.reset()]
    rewards = []
    for _ in range(300):
        ob, reward, _, _ = env.step(np.array([env.action_space.sample()]))
        obs.append(ob)
        rewards.append(float(reward[0]))
    late = np.concatenate(obs[100:])
    # The step counter (0–100, unscaled) is the feature that would dwarf x and y.
    assert np.abs(late).max() < 5 and abs(late[:, 2].mean()) < 1
    assert set(rewards) <= {-1.0, 0.0, 1.0}  # the oracle's payments, not standardised


def test_finished_runs_are_skipped_and_unfinished_ones_rerun(tmp_path: Path) -> None:
    spec = _spec(tmp_path, episodes=1)
    run_experiment(spec)
    stamp = (spec.directory / "episodes.csv").stat().st_mtime_ns
    with pytest.raises(RunFinishedError):
        run_experiment(spec)
    assert (spec.directory / "episodes.csv").stat().st_mtime_ns == stamp
    (spec.directory / "summary.json").unlink()  # interrupted before the end: runs again
    run_experiment(spec)
    assert len(read_episodes(spec.directory)) == 1


def test_a_finished_run_with_other_settings_is_refused_not_skipped(tmp_path: Path) -> None:
    spec = _spec(tmp_path, episodes=1)
    run_experiment(spec)
    summary_file = spec.directory / "summary.json"
    before = summary_file.read_text()
    other = replace(spec, dqn=replace(spec.dqn, train_freq=4))
    with pytest.raises(FinishedRunConflictError, match=r"train_freq: 1 there, 4 here"):
        run_experiment(other)
    with pytest.raises(FinishedRunConflictError, match=r"episodes: 1 there, 2 here"):
        run_experiment(replace(spec, episodes=2))
    assert summary_file.read_text() == before  # refused, not rerun
    # A summary written before a setting existed was trained with that setting's default.
    summary = json.loads(before)
    del summary["settings"]["normalize_obs"]
    summary_file.write_text(json.dumps(summary))
    with pytest.raises(RunFinishedError):
        run_experiment(spec)
    with pytest.raises(FinishedRunConflictError, match="normalize_obs: False there, True here"):
        run_experiment(replace(spec, dqn=replace(spec.dqn, normalize_obs=True)))


def test_a_finished_run_on_another_named_checkpoint_conflicts(tmp_path: Path) -> None:
    spec = replace(_spec(tmp_path), reward="csc", checkpoint=tmp_path / "a.safetensors")
    summary = {"settings": spec.dqn.as_dict(), "episodes": spec.n_episodes}
    assert finished_run_conflicts(spec, {**summary, "checkpoint": str(spec.checkpoint)}) == []
    assert finished_run_conflicts(spec, {**summary, "checkpoint": str(tmp_path / "b.safetensors")})
    # The shipped default is not compared: a re-ship does not orphan the finished runs.
    shipped = replace(spec, checkpoint=None)
    assert (
        finished_run_conflicts(shipped, {**summary, "checkpoint": "models/x/v1.safetensors"}) == []
    )
    assert finished_run_conflicts(spec, {}) == []  # nothing recorded, nothing to compare


def test_the_sweep_script_skips_finished_runs(tmp_path: Path) -> None:
    done = tmp_path / "key" / "oracle" / "s00"
    done.mkdir(parents=True)
    (done / "summary.json").write_text("{}")
    env = {**os.environ, "OUT": str(tmp_path), "TASKS": "key", "REWARDS": "oracle", "SEEDS": "1"}
    result = subprocess.run(
        ["bash", str(ROOT / "experiments" / "scripts" / "rl_all.sh"), "1"],
        env=env, capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout == ""
    assert list((tmp_path / "logs").iterdir()) == []  # nothing was started


def test_final_return_is_the_mean_of_the_last_50() -> None:
    assert final_return(list(range(100))) == pytest.approx(74.5)
    assert final_return([1.0, 3.0]) == 2.0
    with pytest.raises(ValueError):
        final_return([])


def test_curves_and_table_from_finished_runs(tmp_path: Path) -> None:
    sources = (("oracle", 80.0), ("csc-http", 75.0), ("csc-hc-http", 65.0), ("csc-htc-http", 79))
    for source, level in sources:
        for seed in range(3):
            _write_fake_run(tmp_path / "key" / source / f"s{seed:02d}", level + seed)
    _write_fake_run(tmp_path / "key" / "csc-local" / "s00", 1.0, finished=False)
    runs = collect_runs(tmp_path)
    assert set(runs) == {("key", source) for source, _ in sources}
    mean, sem, n = final_stats(runs[("key", "oracle")])
    assert (mean, n) == (pytest.approx(81.0), 3) and sem == pytest.approx(1 / np.sqrt(3))
    table = final_table(runs)
    assert "| oracle + hidden state | 81.0 ± 0.6 (n=3) | 85.7 ± 0.2 |" in table
    assert "| CSC Instance LSTM, h (http) | 76.0 ± 0.6 (n=3) | 72.6 ± 2.3 |" in table
    assert "| CSC Instance LSTM, h and c (http) | 66.0 ± 0.6 (n=3) | 72.6 ± 2.3 |" in table
    assert "| CSC Instance LSTM, h and tanh(c) (http) | 80.0 ± 0.6 (n=3) | 72.6 ± 2.3 |" in table
    ratios = ratio_table(runs)
    assert "| CSC Instance LSTM, h (http) / oracle + hidden state | 0.94 |" in ratios
    assert "| CSC Instance LSTM, h and c (http) / oracle + hidden state | 0.81 |" in ratios
    assert "| oracle + hidden state | 250 (250–250) |" in throughput_table(tmp_path)
    verdict = verdicts(runs)
    assert "h (http) reaches 0.94 of the oracle agent's final return (target 0.90: met)" in verdict
    assert (
        "h and c (http) reaches 0.81 of the oracle agent's final return (target 0.90: missed)"
        in verdict
    )
    # One sentence a task, parts joined by semicolons, with or without the no-hidden part.
    without = verdicts({k: v for k, v in runs.items() if k[1] != "oracle-no-hidden"})
    for line in (verdict, without):
        assert line.endswith(").") and ";." not in line and "; ;" not in line
    assert seed_table(runs) == ""  # 3 seeds a cell: nothing to list
    for seed in range(3, 6):
        _write_fake_run(tmp_path / "key" / "oracle" / f"s{seed:02d}", 80.0)
        _write_fake_run(tmp_path / "key" / "csc-htc-http" / f"s{seed:02d}", 10.0 * seed - 30)
    per_seed = seed_table(collect_runs(tmp_path))
    assert (
        "| key | oracle + hidden state | 80.0, 81.0, 82.0, 80.0, 80.0, 80.0 | 0 of 6 | 0 of 6 |"
        in per_seed
    )
    # 0, 10 and 20 are below 0.25 of the oracle agent's mean, 80.5:
    row = "CSC Instance LSTM, h and tanh(c) (http) | 79.0, 80.0, 81.0, 0.0, 10.0, 20.0 | 3 of 6 | 0"
    assert f"| key | {row}" in per_seed
    png = plot_task("key", runs, tmp_path / "rl-key.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_fell_back_when_a_window_after_learning_dropped_below_the_line() -> None:
    learnt, lost = [30.0] * 25, [5.0] * 25  # of a baseline mean of 40: 0.75 and 0.125
    assert fell_back([0.0] * 25 + learnt + lost + learnt, 40.0)  # recovered: still counted
    assert fell_back(learnt + lost, 40.0)
    assert not fell_back([0.0] * 50 + learnt, 40.0)  # never lost what it learnt
    assert not fell_back(lost + learnt, 40.0)  # low before learning is not falling back
    assert not fell_back(learnt + [15.0] * 25, 40.0)  # 0.375: lower, not below the line
    assert not fell_back(learnt + lost[:24], 40.0)  # an incomplete window is not judged


def test_a_variant_in_its_own_root_is_compared_with_the_baselines_oracle_agent(
    tmp_path: Path,
) -> None:
    for seed in range(5):
        _write_fake_run(tmp_path / "rl" / "key" / "oracle" / f"s{seed:02d}", 80.0)
        _write_fake_run(tmp_path / "rl" / "moving" / "oracle" / f"s{seed:02d}", 50.0)
        _write_fake_run(tmp_path / "variant" / "key" / "csc-htc-local" / f"s{seed:02d}", 60.0)
    runs = with_baseline(collect_runs(tmp_path / "variant"), collect_runs(tmp_path / "rl"))
    assert set(runs) == {("key", "oracle"), ("key", "csc-htc-local")}  # not moving's
    assert "| CSC Instance LSTM, h and tanh(c) (local) / oracle + hidden state | 0.75 |" in (
        ratio_table(runs)
    )
    assert verdicts(runs) == ""  # no served source to judge against the target
    doc = tmp_path / "rl.md"
    doc.write_text("<!-- BEGIN variant -->\nold\n<!-- END variant -->\n")
    roots = ["--runs", str(tmp_path / "variant"), "--baseline-runs", str(tmp_path / "rl")]
    main([*roots, "--out", str(tmp_path), "--doc", str(doc), "--section", "variant"])
    assert "| key | oracle + hidden state | 80.0, 80.0, 80.0, 80.0, 80.0 | 0 of 5 |" in (
        doc.read_text()
    )


def test_doc_section_is_replaced_and_the_rest_kept(tmp_path: Path) -> None:
    for source, level in (("oracle", 80.0), ("csc-http", 60.0)):
        _write_fake_run(tmp_path / "runs" / "key" / source / "s00", level)
    doc = tmp_path / "rl.md"
    doc.write_text("intro\n<!-- BEGIN rl-results -->\nold\n<!-- END rl-results -->\noutro\n")
    main(["--runs", str(tmp_path / "runs"), "--out", str(tmp_path), "--doc", str(doc)])
    text = doc.read_text()
    assert text.startswith("intro\n<!-- BEGIN rl-results -->\n") and text.endswith("outro\n")
    assert "old" not in text and "(target 0.90: missed)" in text
    with pytest.raises(ValueError, match="markers"):
        write_section(doc, "no-such-section", "y")


def _write_fake_run(directory: Path, level: float, finished: bool = True) -> None:
    directory.mkdir(parents=True)
    with (directory / "episodes.csv").open("w") as f:
        f.write("episode,length,env_steps,oracle_return,agent_return,seconds\n")
        for i in range(100):
            value = level if i >= 50 else 0.0
            f.write(f"{i},100,{100 * (i + 1)},{value},{value},{i * 0.1}\n")
    if finished:
        (directory / "summary.json").write_text('{"env_steps_per_s": 250.0}')


@pytest.fixture
def key_checkpoint(nav_checkpoint: Callable[[str], Path]) -> Path:
    return nav_checkpoint("key")


def test_a_learnt_reward_run_is_judged_by_the_oracle(tmp_path: Path, key_checkpoint: Path) -> None:
    spec = _spec(tmp_path, reward="csc", via="local", checkpoint=key_checkpoint, episodes=2)
    summary = run_experiment(spec)
    assert spec.directory == tmp_path / "key" / "csc-local" / "s03"
    assert summary["model"] == "key-csc" and summary["model_version"] == 1
    assert summary["content_hash"].startswith("sha256:")
    episodes = read_episodes(spec.directory)
    # An untrained model pays something else than the oracle; the log keeps both.
    assert all(e.agent_return != e.oracle_return for e in episodes)
    assert summary["final_oracle_return"] == pytest.approx(
        np.mean([e.oracle_return for e in episodes])
    )
    assert summary["observe"] == "h" and summary["source"] == "csc-local"


def test_an_agent_can_see_h_and_c(tmp_path: Path, key_checkpoint: Path) -> None:
    spec = _spec(
        tmp_path, reward="csc", via="local", checkpoint=key_checkpoint, episodes=1, observe="hc"
    )
    env = make_reward_env(spec)
    assert env.observation_space.shape == (6,)  # x, y, h_1, h_2, c_1, c_2
    env.close()
    summary = run_experiment(spec)
    assert spec.directory == tmp_path / "key" / "csc-hc-local" / "s03"
    assert summary["observe"] == "hc" and summary["source"] == "csc-hc-local"
    assert _spec(tmp_path, reward="csc", via="http", observe="htc").directory == (
        tmp_path / "key" / "csc-htc-http" / "s03"
    )
    with pytest.raises(ValueError, match="observe must be one of h, hc, htc"):
        _spec(tmp_path, reward="csc", observe="c")


def test_observe_is_for_learnt_rewards_only() -> None:
    with pytest.raises(RLUsageError, match="--observe hc is for a learnt reward"):
        run_rl(
            task="key", reward="oracle", via="local", url=None, model=None, checkpoint=None,
            episodes=1, seeds=1, first_seed=0, train_freq=None, out=Path("unused"),
            progress=False, observe="hc",
        )  # fmt: skip


def test_the_cell_probe_tabulates_h_and_c_beside_the_oracle(
    tmp_path: Path, key_checkpoint: Path
) -> None:
    from experiments.rl.cell_probe import main as cell_probe
    from experiments.rl.cell_probe import probe_table

    table = probe_table("key", key_checkpoint, [0.5, 0.5], steps=20, every=10)
    rows = [line for line in table.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[0] for row in rows] == ["| 1", "| 10", "| 20"]
    doc = tmp_path / "rl.md"
    doc.write_text("<!-- BEGIN cell-probe -->\n<!-- END cell-probe -->\n")
    cell_probe(["--task", "key", "--at", "0.5", "0.5", "--steps", "20", "--checkpoint",
                str(key_checkpoint), "--doc", str(doc)])  # fmt: skip
    assert (
        "key-csc v1" in doc.read_text()
        and "From `python -m experiments.rl.cell_probe" in doc.read_text()
    )


def test_the_models_table_finds_each_runs_checkpoint_by_its_hash(
    tmp_path: Path, key_checkpoint: Path
) -> None:
    from experiments.rl.curves import models_table
    from spectator.models import ModelConfig, build_model, load_checkpoint, save_checkpoint
    from spectator.models.checkpoint_format import read_checkpoint

    digest = read_checkpoint(key_checkpoint).metadata["content_hash"]
    runs = tmp_path / "runs"
    _write_fake_run(runs / "key" / "csc-htc-http" / "s00", 80.0)
    summary = runs / "key" / "csc-htc-http" / "s00" / "summary.json"
    summary.write_text(json.dumps({"model": "key-csc", "model_version": 1, "content_hash": digest}))
    # A copy with the same name and version but other weights comes first: it must be skipped.
    other = tmp_path / "copy" / "key-csc" / "v1.safetensors"
    other.parent.mkdir(parents=True)
    save_checkpoint(build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y"))),
                    other, task="key", seed=1)  # fmt: skip
    other.with_suffix(".json").write_text('{"test_reward_mse": 9.0, "run": "runs/key/csc/r09"}')
    key_checkpoint.with_suffix(".json").write_text(
        '{"test_reward_mse": 0.25, "test_return_mse": 0.5, "run": "runs/key/csc/r03"}'
    )
    table = models_table(runs, [other.parent.parent, key_checkpoint.parent.parent])
    assert f"| key-csc v1 | `{digest[:15]}` | 1 | 0.25 | 0.5 | runs/key/csc/r03 |" in table
    assert "| – | – | – |" in models_table(runs, [other.parent.parent])
    # Runs on a run's own file, shipped since (other metadata, so another hash, but the
    # shipped file records the run file's hash as its weights'): found by that.
    shipped = tmp_path / "shipped" / "key-csc" / "v3.safetensors"
    shipped.parent.mkdir(parents=True)
    ckpt = load_checkpoint(key_checkpoint)
    save_checkpoint(ckpt.model, shipped, task="key", version=3, extra={"weights_hash": digest})
    shipped.with_suffix(".json").write_text('{"test_reward_mse": 0.25, "run": "runs/key/csc/r03"}')
    table = models_table(runs, [other.parent.parent, shipped.parent.parent])
    assert "| key-csc v3's weights (its run's own file) | " in table and "runs/key/csc/r03" in table


def _ensemble_checkpoint(tmp_path: Path, members: int) -> Path:
    from spectator.models import EnsembleRewardModel, ModelConfig, build_model, save_checkpoint

    config = ModelConfig.from_preset("csc", "nav2d", obs_dim=2, obs_names=("x", "y"))
    built = []
    for seed in range(members):
        torch.manual_seed(seed)
        built.append(build_model(config))
    path = tmp_path / "key-ens-csc" / "v1.safetensors"
    model = EnsembleRewardModel(built) if members > 1 else built[0]
    save_checkpoint(model, path, task="key")
    return path


def test_an_ensembles_first_member_hidden_keeps_the_state_and_member_0s_h(
    tmp_path: Path,
) -> None:
    from spectator.models import EnsembleRewardModel, load_checkpoint

    path = _ensemble_checkpoint(tmp_path, 3)
    ensemble = load_checkpoint(path).model
    assert isinstance(ensemble, EnsembleRewardModel)
    every = make_reward_env(RLRunSpec("key", "csc", 0, tmp_path, checkpoint=path))
    first = make_reward_env(RLRunSpec("key", "csc", 0, tmp_path, checkpoint=path, hidden="first"))
    H = ensemble.member_hidden_size
    assert every.observation_space.shape == (2 + 3 * H,)
    assert first.observation_space.shape == (2 + H,)
    a, _ = every.reset(seed=1)
    b, _ = first.reset(seed=1)
    np.testing.assert_array_equal(b, a[: 2 + H])
    for action in (1, 2, 4, 4, 0):
        a, ra, *_ = every.step(action)
        b, rb, *_ = first.step(action)
        assert ra == rb  # the members' mean reward either way
        np.testing.assert_array_equal(b, a[: 2 + H])
    spec = RLRunSpec("key", "csc", 2, tmp_path, checkpoint=path, hidden="first")
    assert spec.directory == tmp_path / "key" / "csc-local-first" / "s02"


def test_first_member_hidden_needs_an_ensemble_in_process(tmp_path: Path) -> None:
    single = _ensemble_checkpoint(tmp_path, 1)
    with pytest.raises(RLUsageError, match="needs an ensemble checkpoint"):
        run_rl(task="key", reward="csc", via="local", url=None, model=None, checkpoint=single,
               episodes=1, seeds=1, first_seed=0, train_freq=None, out=tmp_path,
               progress=False, hidden="first")  # fmt: skip
    with pytest.raises(ValueError, match="in-process"):
        RLRunSpec("key", "csc", 0, tmp_path, via="http", hidden="first")
    with pytest.raises(ValueError, match="hidden"):
        RLRunSpec("key", "csc", 0, tmp_path, hidden="middle")  # type: ignore[arg-type]
