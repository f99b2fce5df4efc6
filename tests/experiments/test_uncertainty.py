"""The uncertainty study (experiments/uncertainty): rank statistics, the out-of-distribution
trajectories, the per-task figures on a tiny ensemble, and the page rendered from them."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from experiments.uncertainty.report import findings_section, load_results, write_report
from experiments.uncertainty.rl_episodes import RLEpisodes
from experiments.uncertainty.stats import auroc, rankdata, spearman, spearman_ci
from experiments.uncertainty.study import find_ensemble, study_task, write_summary_csv
from experiments.uncertainty.trajectories import (
    GOAL_TASKS,
    cell_bounds,
    goal_directed_episodes,
    rarest_cells,
    stay_in_cells,
    visit_histogram,
)
from spectator.tasks.registry import make_oracle

# -- statistics -------------------------------------------------------------------------------


def test_ranks_average_ties() -> None:
    assert rankdata([10, 20, 20, 5]).tolist() == [2.0, 3.5, 3.5, 1.0]
    assert rankdata([7, 7, 7]).tolist() == [2.0, 2.0, 2.0]
    assert rankdata([]).tolist() == []


def test_spearman_with_ties_matches_the_hand_computed_value() -> None:
    # ranks x = 1, 2.5, 2.5, 4 and y = 1, 3, 2, 4: Σdxdy = 4.5, Σdx² = 4.5, Σdy² = 5,
    # so ρ = 4.5 / √(4.5 · 5) = 3 / √10.
    rho = spearman([1.0, 2.0, 2.0, 3.0], [1.0, 3.0, 2.0, 4.0])
    assert rho == pytest.approx(3 / math.sqrt(10))
    assert spearman([1, 2, 3], [30, 20, 10]) == pytest.approx(-1.0)
    x = np.random.default_rng(0).normal(size=50)
    assert spearman(x, np.exp(3 * x)) == pytest.approx(1.0)  # ranks only
    assert spearman([1, 1, 1], [1, 2, 3]) is None
    with pytest.raises(ValueError):
        spearman([1, 2], [1, 2, 3])


def test_spearman_interval_contains_the_estimate_and_resamples_groups() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=200)
    y = x + rng.normal(size=200)
    rho = spearman(x, y)
    interval = spearman_ci(x, y, n_boot=200)
    assert rho is not None and interval is not None
    assert interval[0] < rho < interval[1]
    groups = np.repeat(np.arange(20), 10)
    grouped = spearman_ci(x, y, groups=groups, n_boot=200)
    assert grouped is not None and grouped[0] < rho < grouped[1]


def test_auroc_counts_ties_as_half() -> None:
    # pairs (3,1) (3,2) (2,1) win, (2,2) ties: 3.5 of 4
    assert auroc([3.0, 2.0], [1.0, 2.0]) == pytest.approx(0.875)
    assert auroc([5, 6], [1, 2]) == 1.0
    assert auroc([1, 2], [5, 6]) == 0.0
    assert auroc([], [1.0]) is None


# -- trajectories -----------------------------------------------------------------------------


@pytest.mark.parametrize("task", sorted(GOAL_TASKS))
def test_goal_directed_episodes_stay_in_the_square_and_earn(task: str) -> None:
    states = goal_directed_episodes(task, 6, np.random.default_rng(0), epsilon=0.1)
    assert states.shape == (6, 100, 2) and states.dtype == np.float32
    assert states.min() >= 0.0 and states.max() <= 1.0
    # moves of one step (0.1) plus the environment's noise, never a jump
    assert np.abs(np.diff(states, axis=1)).max() < 0.25
    returns = make_oracle(task).run_batch(states).returns
    assert returns.mean() > 10.0  # it goes for the reward (random walks earn ~0 on most)


def test_rarest_cells_have_the_fewest_visits() -> None:
    rng = np.random.default_rng(0)
    # Visits everywhere but three cells, and one more cell visited only twice.
    points = rng.uniform(0, 1, (20_000, 2))
    empty = [(0, 19), (7, 3), (19, 0)]
    for cell in [*empty, (12, 12)]:
        box = cell_bounds(cell, 20)
        points = points[~box.contains_batch(points)]
    twice = cell_bounds((12, 12), 20)
    points = np.vstack([points, [[twice.x0 + 0.01, twice.y0 + 0.01]] * 2])
    histogram = visit_histogram(points, 20)
    assert histogram.sum() == len(points)
    cells = rarest_cells(histogram, 4)
    assert sorted(cells[:3]) == sorted(empty)
    assert cells[3] == (12, 12)
    chosen = [int(histogram[c]) for c in cells]
    others = [int(v) for k, v in np.ndenumerate(histogram) if k not in cells]
    assert max(chosen) <= min(others)
    assert chosen[:3] == [0, 0, 0] and chosen[3] == 2


def test_trajectories_stay_near_their_cells() -> None:
    cells = [(0, 0), (19, 19), (3, 17)]
    states = stay_in_cells(cells, 9, np.random.default_rng(0), bins=20)
    assert states.shape == (9, 100, 2) and states.dtype == np.float32
    assert states.min() >= 0.0 and states.max() <= 1.0
    for k in range(9):
        box = cell_bounds(cells[k % 3], 20)
        assert box.contains(*states[k, 0])  # starts inside its cell
        centre = np.array([(box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2])
        assert np.abs(states[k] - centre).max() < 0.15  # and stays near it
    # far more of their time in their cells than a random walk would spend in one
    inside = np.mean(
        [cell_bounds(cells[k % 3], 20).contains_batch(states[k]).mean() for k in range(9)]
    )
    assert inside > 0.3


# -- the study on a tiny ensemble -------------------------------------------------------------


def _tiny_ensemble(k: int = 3) -> Any:
    import torch

    from spectator.models import EnsembleRewardModel, ModelConfig, build_model, fit_zscore

    members = []
    for i in range(k):
        torch.manual_seed(i)
        config = ModelConfig.from_preset(
            "csc", "nav2d", obs_names=("x", "y"), normaliser=fit_zscore(np.full((4, 2), 0.5))
        )
        members.append(build_model(config))
    return EnsembleRewardModel(members).eval()


def _tiny_bags(n: int = 40) -> Any:
    from spectator.training.bags import Bags
    from spectator.training.datasets.nav_generation import random_walks

    states = random_walks(np.random.default_rng(0), n)
    trace = make_oracle("key").run_batch(states)
    return Bags(
        states,
        np.full(n, 100, dtype=np.int64),
        trace.returns.astype(np.float32),
        trace.rewards.astype(np.float32),
    )


@pytest.fixture(scope="module")
def tiny_result() -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    ensemble = _tiny_ensemble()
    rl_states = goal_directed_episodes("key", 4, np.random.default_rng(5))
    rl = RLEpisodes(
        rl_states,
        make_oracle("key").run_batch(rl_states).returns,
        {"agent": "DoubleDQN", "seed": 0, "episodes_trained": 9, "episodes_kept": 4,
         "wall_s": 1.0, "mean_oracle_return_kept": 50.0},
    )  # fmt: skip
    return study_task(
        "key", ensemble, _tiny_bags(), split_seed=0, episodes=7, cells=3, rl=rl, n_boot=20
    )


def test_study_task_writes_every_field(tiny_result: dict[str, Any]) -> None:
    r = json.loads(json.dumps(tiny_result))  # JSON-ready
    assert r["task"] == "key" and r["members"] == 3 and r["split_seed"] == 0
    assert set(r["families"]) == {"test", "goal", "rare", "rl"}
    n_test = r["bags"]["test"]
    assert r["families"]["test"]["n"] == n_test and r["families"]["goal"]["n"] == 7
    assert r["families"]["rl"]["n"] == 4 and r["families"]["rl"]["steps"] == 400
    for name, f in r["families"].items():
        assert len(r["samples"][name]["return_std"]) == f["n"]
        assert f["mean_return_std"] >= 0 and f["return_mse"] >= 0
        if name != "test":
            assert 0.0 <= f["auroc_return_std"] <= 1.0
            assert f["std_ratio"] > 0
    assert r["correlation"]["return"]["n"] == n_test
    assert r["correlation"]["reward"]["n"] == 100 * n_test
    assert -1.0 <= r["correlation"]["return"]["spearman"] <= 1.0
    assert r["visits"]["bins"] == 20 and len(r["visits"]["rare_cells"]) == 3
    assert r["visits"]["rare_cell_visits"] == sorted(r["visits"]["rare_cell_visits"])
    assert r["rl"]["episodes_kept"] == 4
    # the goal policy's true returns are the oracle's
    assert r["families"]["goal"]["mean_true_return"] > 10.0


def test_study_accuracy_is_the_repository_metric(tiny_result: dict[str, Any]) -> None:
    from spectator.training.datasets import split_indices
    from spectator.training.metrics import evaluate_bags

    bags = _tiny_bags()
    ensemble = _tiny_ensemble()
    test = bags.subset(split_indices(len(bags), 0)[2])
    a = tiny_result["accuracy"]
    members = [evaluate_bags(m, test).reward_mse for m in ensemble.members]
    assert [m["test_reward_mse"] for m in a["members"]] == pytest.approx(members)
    assert a["median_member"]["test_reward_mse"] == pytest.approx(float(np.median(members)))
    mean = evaluate_bags(ensemble, test)
    assert a["ensemble"]["test_reward_mse"] == pytest.approx(mean.reward_mse)
    assert a["ensemble_at_least_median_reward"] == (mean.reward_mse <= np.median(members))
    # the test family's error is the same metric, from predict_with_std
    assert tiny_result["families"]["test"]["return_mse"] == pytest.approx(mean.return_mse, rel=1e-4)


def test_find_ensemble_reads_the_shipped_checkpoint_and_refuses_mixed_splits(
    tmp_path: Path,
) -> None:
    from spectator.models import save_checkpoint

    assert find_ensemble("key", checkpoints=tmp_path, runs=tmp_path) is None
    ensemble = _tiny_ensemble(2)
    folder = tmp_path / "key-ens-csc"
    records = [{"run": "r00", "split_seed": 0}, {"run": "r01", "split_seed": 0}]
    save_checkpoint(ensemble, folder / "v1.safetensors", task="key",
                    extra={"member_metrics": records})  # fmt: skip
    found = find_ensemble("key", checkpoints=tmp_path, runs=tmp_path)
    assert found is not None and found.split_seed == 0 and "v1" in found.description
    mixed = [{"run": "r00", "split_seed": 0}, {"run": "r01", "split_seed": 1}]
    save_checkpoint(ensemble, folder / "v2.safetensors", task="key", version=2,
                    extra={"member_metrics": mixed})  # fmt: skip
    with pytest.raises(ValueError, match="different splits"):
        find_ensemble("key", checkpoints=tmp_path, runs=tmp_path)


# -- the report -------------------------------------------------------------------------------


def _fixture(task: str, *, rho: float, ensemble_mse: float, std_ratio: float) -> dict[str, Any]:
    """A study result with hand-picked numbers (the fields the report reads)."""

    def family(n: int, std: float, err: float, ratio: float | None) -> dict[str, Any]:
        f: dict[str, Any] = {
            "description": "fixture", "n": n, "steps": 100 * n, "mean_return_std": std,
            "median_return_std": std, "mean_reward_std": std / 100,
            "mean_abs_return_error": err, "return_mse": err**2, "reward_mse": 0.01,
            "mean_abs_reward_error": 0.01, "mean_true_return": 5.0, "mean_pred_return": 4.0,
            "spearman_return": rho, "spearman_return_ci95": [rho - 0.1, rho + 0.1],
            "spearman_reward": 0.5, "spearman_reward_ci95": [0.4, 0.6],
        }  # fmt: skip
        if ratio is not None:
            f.update(auroc_return_std=0.9, auroc_mean_reward_std=0.8, std_ratio=ratio,
                     error_ratio=3.0)  # fmt: skip
        return f

    members = [0.010, 0.020, 0.030]
    return {
        "task": task,
        "command": f"python -m experiments.uncertainty --tasks {task}",
        "source": f"models/checkpoints/{task}-ens-csc/v1.safetensors (3 members)",
        "members": 3, "arch": "csc", "label_scale": 1.0, "split_seed": 0,
        "bags": {"train": 4000, "test": 500},
        "train_returns": {"min": 0.0, "max": 30.0, "mean": 2.0},
        "accuracy": {
            "members": [{"member": k, "test_return_mse": 10 * v, "test_reward_mse": v}
                        for k, v in enumerate(members)],
            "ensemble": {"test_return_mse": 10 * ensemble_mse, "test_reward_mse": ensemble_mse},
            "median_member": {"test_return_mse": 0.2, "test_reward_mse": 0.020},
            "best_member": {"test_return_mse": 0.1, "test_reward_mse": 0.010},
            "ensemble_at_least_median_reward": ensemble_mse <= 0.020,
            "ensemble_at_least_median_return": ensemble_mse <= 0.020,
        },
        "correlation": {
            "return": {"spearman": rho, "ci95": [rho - 0.1, rho + 0.1], "n": 500,
                       "meets_target": rho >= 0.3},
            "reward": {"spearman": 0.5, "ci95": [0.4, 0.6], "n": 50000},
        },
        "families": {
            "test": family(500, 1.0, 2.0, None),
            "goal": family(300, std_ratio, 6.0, std_ratio),
        },
        "pooled": {"families": ["test", "goal"], "spearman_return": 0.4,
                   "spearman_reward": 0.5},
        "visits": {"bins": 20, "rare_cells": [[0, 0]], "rare_cell_visits": [3],
                   "median_cell_visits": 900.0, "zero_cells": 0, "train_steps": 400000},
        "rl": {"skipped": "no RL agent trained for this task (--rl-tasks)"},
        "samples": {
            "test": {"return_std": [0.5, 1.0, 1.5], "abs_return_error": [1.0, 2.0, 3.0]},
            "goal": {"return_std": [2.0, 3.0], "abs_return_error": [5.0, 7.0]},
        },
    }  # fmt: skip


def test_report_renders_the_page_from_fixture_results(tmp_path: Path) -> None:
    results = tmp_path / "results"
    results.mkdir()
    for task, rho, mse in (("key", 0.45, 0.015), ("timer", 0.10, 0.025)):
        fixture = _fixture(task, rho=rho, ensemble_mse=mse, std_ratio=2.5)
        (results / f"{task}.json").write_text(json.dumps(fixture))
    page, figures = tmp_path / "docs" / "uncertainty.md", tmp_path / "docs"
    written = write_report(results, page, figures)
    assert (figures / "uncertainty-key.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (figures / "uncertainty-timer.png") in written
    text = page.read_text()
    for name in ("status", "findings", "accuracy", "correlation", "ood", "figures"):
        assert f"<!-- BEGIN uncertainty-{name} -->" in text
    assert "Not in this page: moving, charger" in text
    assert "1 of 2 tasks (key)" in text and "not on timer" in text  # accuracy verdict
    assert "≥ 0.3 on 1 of 2 tasks (timer 0.10, key 0.45)" in text
    assert "not settled yet" in text
    assert "| key | 0.0100, 0.0200, 0.0300 | 0.0200 | 0.0200 | 0.0150 | yes |" in text
    assert "| timer | 0.0100, 0.0200, 0.0300 | 0.0200 | 0.0200 | 0.0250 | **no** |" in text
    assert "python -m experiments.uncertainty --tasks key" in text
    assert "](uncertainty-key.png)" in text

    # Prose outside the markers survives a rerun; the sections are replaced, not appended.
    page.write_text(text.replace("## Findings", "## Findings\n\nA hand-written line."))
    write_report(results, page, figures)
    again = page.read_text()
    assert "A hand-written line." in again
    assert again.count("<!-- BEGIN uncertainty-findings -->") == 1

    write_summary_csv(results)
    rows = (results / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("task,family,n,") and len(rows) == 1 + 4


def test_findings_settle_the_target_only_when_the_numbers_do(tmp_path: Path) -> None:
    def results(rhos: dict[str, float]) -> dict[str, dict[str, Any]]:
        folder = tmp_path / f"case{len(list(tmp_path.iterdir()))}"
        folder.mkdir()
        for task, rho in rhos.items():
            fixture = _fixture(task, rho=rho, ensemble_mse=0.01, std_ratio=0.5)
            (folder / f"{task}.json").write_text(json.dumps(fixture))
        return load_results(folder)

    met = findings_section(results({"timer": 0.4, "key": 0.5, "charger": 0.31}))
    assert "is met." in met
    not_met = findings_section(results({"timer": 0.1, "key": 0.2, "charger": 0.5}))
    assert "is not met." in not_met
    open_ = findings_section(results({"key": 0.5, "charger": 0.5}))
    assert "not settled yet (2 of the 4 tasks not studied)" in open_
    # std_ratio 0.5 with error_ratio 3: they move apart, and the page says so
    assert "above the test bags' on 0 of 2 tasks" in open_
    assert "move the same way on 0 of 2" in open_
    assert "got the same" not in open_

    flat = _fixture("key", rho=0.5, ensemble_mse=0.01, std_ratio=2.0)
    flat["families"]["goal"].update(distinct_return_std=1, distinct_pred_return=1)
    folder = tmp_path / "flat"
    folder.mkdir()
    (folder / "key.json").write_text(json.dumps(flat))
    text = findings_section(load_results(folder))
    assert "On key every trajectory of this family got the same predicted return" in text
    assert "the std grew by less than the error on key" in text  # × 2 against × 3


# -- Lunar Lander beside the 2D target (its families: test_uncertainty_lunar.py) ------------


def test_the_page_shows_lunar_lander_outside_the_2d_target(tmp_path: Path) -> None:
    # Lunar Lander as an older record had it: its test bags only (no grid, no families).
    results = tmp_path / "results"
    results.mkdir()
    for task, rho in (("key", 0.45), ("timer", 0.10), ("lunar_lander", 0.60)):
        fixture = _fixture(task, rho=rho, ensemble_mse=0.015, std_ratio=2.5)
        if task == "lunar_lander":
            fixture["visits"] = None
            fixture["families"] = {"test": fixture["families"]["test"]}
            fixture["samples"] = {"test": fixture["samples"]["test"]}
            fixture["rl"] = {"skipped": "test bags only: the generated families are built for "
                                        "the 2D tasks"}  # fmt: skip
        (results / f"{task}.json").write_text(json.dumps(fixture))
    page = tmp_path / "docs" / "uncertainty.md"
    write_report(results, page, tmp_path / "docs")
    text = page.read_text()
    # The target counts the 2D tasks; Lunar Lander is reported beside it.
    assert "≥ 0.3 on 1 of 2 2D tasks (timer 0.10, key 0.45)" in text
    assert "Outside the target: lunar_lander 0.60." in text
    assert "Not in this page: moving, charger" in text  # not Lunar Lander
    assert "| lunar_lander | 0.0100, 0.0200, 0.0300 |" in text  # in the accuracy table
    ood = text[text.index("<!-- BEGIN uncertainty-ood -->") :]
    assert "**lunar_lander**" in ood
    assert "Test bags only: the generated families are built for the 2D tasks." in ood
    assert (tmp_path / "docs" / "uncertainty-lunar_lander.png").exists()
    rows = write_summary_csv(results).read_text().splitlines()
    assert [r.split(",")[:2] for r in rows[1:]][-1] == ["lunar_lander", "test"]
