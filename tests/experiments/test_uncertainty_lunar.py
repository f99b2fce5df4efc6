"""The uncertainty study on Lunar Lander (experiments/uncertainty/lunar_families.py and its
wiring): the random-action and cell-holding families, the position grid and its rarest
holdable cells, the SAC agent's variable-length late episodes, and the study and the page on
a tiny scripted-pilot dataset and a tiny ensemble."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from experiments.uncertainty.lunar_families import (
    GROUND_CEILING,
    PositionGrid,
    hold_cell_episodes,
    holdable_cells,
    position_histogram,
    random_action_episodes,
    rarest_holdable_cells,
)
from experiments.uncertainty.report import write_report
from experiments.uncertainty.rl_episodes import RLEpisodes, oracle_agent_episodes
from experiments.uncertainty.study import study_task, write_summary_csv
from spectator.tasks.lunar_lander_env import LUNAR_EPISODE_STEPS, make_lunar_lander_env
from spectator.tasks.registry import make_oracle
from spectator.training.datasets.lunar_controller import sample_plan
from spectator.training.datasets.lunar_generation import REALISABLE_CLASSES, fly_episode


def _scripted(n: int, seed: int) -> list[np.ndarray]:
    """``n`` episodes of the training data's scripted pilots, one per realisable class in turn."""
    rng = np.random.default_rng(seed)
    env = make_lunar_lander_env()
    try:
        return [
            fly_episode(
                env, sample_plan(rng, REALISABLE_CLASSES[k % 9]), int(rng.integers(2**31 - 1)), rng
            )
            for k in range(n)
        ]
    finally:
        env.close()


def _spin_jitter(states: np.ndarray) -> float:
    """Mean absolute change of the angular velocity from one step to the next."""
    return float(np.abs(np.diff(states[:, 5])).mean())


# -- the families -----------------------------------------------------------------------------


def test_random_action_episodes_are_valid_flights_unlike_the_pilots() -> None:
    episodes = random_action_episodes(6, np.random.default_rng(0))
    assert len(episodes) == 6
    for e in episodes:
        assert e.dtype == np.float32 and e.ndim == 2 and e.shape[1] == 8
        assert 1 <= len(e) <= LUNAR_EPISODE_STEPS
        assert np.abs(e[:, 0]).max() <= 1.0  # the off-screen state that ends one is not kept
    assert len({len(e) for e in episodes}) > 1  # some leave the screen early: lengths vary
    again = random_action_episodes(6, np.random.default_rng(0))
    assert all(np.array_equal(a, b) for a, b in zip(episodes, again, strict=True))
    # A random throttle jolts the lander's spin every step; the pilots' flight law does not.
    scripted = _scripted(6, seed=1)
    assert min(map(_spin_jitter, episodes)) > max(map(_spin_jitter, scripted))


def test_position_grid_covers_the_positions_and_counts_them() -> None:
    rng = np.random.default_rng(0)
    positions = np.column_stack([rng.uniform(-1, 1, 5000), rng.uniform(-0.3, 1.7, 5000)])
    grid, histogram = position_histogram(positions, bins=20)
    assert grid.x_range == (positions[:, 0].min(), positions[:, 0].max())
    assert grid.y_range == (positions[:, 1].min(), positions[:, 1].max())
    assert histogram.shape == (20, 20) and histogram.sum() == len(positions)
    cell = (3, 17)
    inside = grid.contains(cell, positions)
    assert inside.sum() == histogram[cell]
    x0, y0, x1, y1 = grid.bounds(cell)
    assert grid.centre(cell) == pytest.approx(((x0 + x1) / 2, (y0 + y1) / 2))
    # each position's own cell's count (the upper edges in the last cells), 0 outside
    visits = grid.visits_at(histogram, positions)
    assert (visits >= 1).all()
    assert visits.sum() == (histogram.astype(np.int64) ** 2).sum()  # each cell n times n
    outside = np.array([[0.0, 1.8], [-1.2, 0.5], [0.0, -0.4]])
    assert grid.visits_at(histogram, outside).tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="no area"):
        position_histogram(np.zeros((5, 2)))


def test_only_cells_above_the_highest_ground_can_be_held() -> None:
    assert GROUND_CEILING == pytest.approx(0.5)  # gymnasium's terrain: at most H/2, pad at H/4
    grid = PositionGrid((-1.0, 1.0), (-0.5, 1.5), 20)  # cells 0.1 high: rows from y = -0.5
    mask = holdable_cells(grid)
    lower = np.array([grid.bounds((0, j))[1] for j in range(20)])
    assert (mask[0] == (lower >= 0.5 - 1e-9)).all() and mask[:, 10].all() and not mask[:, 9].any()
    assert (mask == mask[:1]).all()  # the rule is the height, whatever the x


def test_the_rarest_holdable_cells_are_the_least_visited_ones_a_lander_can_hold() -> None:
    grid = PositionGrid((-1.0, 1.0), (-0.5, 1.5), 20)
    histogram = np.full((20, 20), 100, dtype=np.int64)
    histogram[:, :3] = 0  # never visited, but under the ground: not candidates
    histogram[4, 15], histogram[17, 19], histogram[0, 12], histogram[9, 10] = 1, 2, 3, 3
    mask = holdable_cells(grid)
    cells = rarest_holdable_cells(histogram, mask, 4)
    assert cells == [(4, 15), (17, 19), (0, 12), (9, 10)]  # fewest first, ties row-major
    chosen = [int(histogram[c]) for c in cells]
    others = [int(histogram[k]) for k in zip(*np.nonzero(mask), strict=True) if k not in cells]
    assert max(chosen) <= min(others)
    with pytest.raises(ValueError, match="can be held"):
        rarest_holdable_cells(histogram, mask, 401)


def test_hold_episodes_take_the_cells_in_turn_and_settle_at_their_centres() -> None:
    grid = PositionGrid((-1.0, 1.0), (0.0, 2.0), 10)
    cells = [(5, 6), (3, 4)]  # centres (0.1, 1.3) and (-0.3, 0.9)
    episodes = hold_cell_episodes(grid, cells, 3, np.random.default_rng(0), noise_std=0.05)
    assert len(episodes) == 3
    for k, e in enumerate(episodes):
        assert e.dtype == np.float32 and e.shape == (LUNAR_EPISODE_STEPS, 8)
        centre = np.array(grid.centre(cells[k % 2]))
        settled = e[300:, :2].mean(axis=0)
        assert np.abs(settled - centre).max() < 0.1, (k, settled, centre)
        assert grid.contains(cells[k % 2], e[300:, :2]).mean() > 0.5
    with pytest.raises(ValueError, match="at least one cell"):
        hold_cell_episodes(grid, [], 1, np.random.default_rng(0))


# -- the RL agent's late episodes -------------------------------------------------------------


def test_lunar_rl_episodes_keep_variable_lengths_and_cache_them(tmp_path: Path) -> None:
    started = time.perf_counter()
    rl = oracle_agent_episodes("lunar_lander", episodes=2, keep=2, seed=0, cache=tmp_path)
    assert time.perf_counter() - started < 60
    assert rl.record["agent"] == "SAC" and rl.record["settings"]["train_freq"] == 4
    assert rl.record["episodes_trained"] == 2 and rl.record["episodes_kept"] == 2
    assert rl.states.shape == (2, LUNAR_EPISODE_STEPS, 8) and rl.lengths is not None
    trajectories = rl.trajectories()
    assert [len(t) for t in trajectories] == rl.lengths.tolist()
    for t, padded, n in zip(trajectories, rl.states, rl.lengths, strict=True):
        assert 1 <= n <= LUNAR_EPISODE_STEPS and not padded[n:].any()
        assert np.abs(t[:, 0]).max() <= 1.0
    # the returns are the oracle's on the kept states
    oracle = make_oracle("lunar_lander")
    assert [oracle.run(t).returns for t in trajectories] == pytest.approx(rl.returns.tolist())
    (cached,) = tmp_path.glob("lunar_lander-oracle-e2-k2-f4-s00.npz")
    again = oracle_agent_episodes("lunar_lander", episodes=2, keep=2, seed=0, cache=tmp_path)
    assert again.record == rl.record and again.lengths is not None
    assert np.array_equal(again.states, rl.states)
    assert np.array_equal(again.lengths, rl.lengths)
    assert cached.exists()


def test_a_2d_cache_without_lengths_still_reads(tmp_path: Path) -> None:
    states = np.zeros((3, 100, 2), dtype=np.float32)
    path = tmp_path / "key-oracle-e5-k3-s00.npz"
    np.savez_compressed(path, states=states, returns=np.zeros(3), record=json.dumps({"a": 1}))
    rl = oracle_agent_episodes("key", episodes=5, keep=3, seed=0, cache=tmp_path)
    assert rl.lengths is None and len(rl.trajectories()) == 3
    assert rl.trajectories()[0].shape == (100, 2)


# -- the study and the page on a tiny ensemble ------------------------------------------------


def _tiny_lunar_ensemble(bags: Any, k: int = 3) -> Any:
    import torch

    from spectator.models import EnsembleRewardModel, ModelConfig, build_model, fit_zscore

    members = []
    for i in range(k):
        torch.manual_seed(i)
        config = ModelConfig.from_preset("csc", "lunar", normaliser=fit_zscore(bags.valid_steps()))
        members.append(build_model(config))
    return EnsembleRewardModel(members).eval()


def _tiny_lunar_bags(n: int = 30) -> Any:
    from spectator.training.bags import Bags

    episodes = _scripted(n, seed=2)
    oracle = make_oracle("lunar_lander")
    obs = np.zeros((n, LUNAR_EPISODE_STEPS, 8), dtype=np.float32)
    rewards = np.zeros((n, LUNAR_EPISODE_STEPS), dtype=np.float32)
    lengths = np.array([len(e) for e in episodes], dtype=np.int64)
    for k, e in enumerate(episodes):
        obs[k, : len(e)] = e
        rewards[k, : len(e)] = oracle.run(e).rewards
    return Bags(obs, lengths, rewards.sum(1), rewards)


@pytest.fixture(scope="module")
def lunar_result() -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    bags = _tiny_lunar_bags()
    episodes = random_action_episodes(3, np.random.default_rng(9))
    padded = np.zeros((3, LUNAR_EPISODE_STEPS, 8), dtype=np.float32)
    for k, e in enumerate(episodes):
        padded[k, : len(e)] = e
    oracle = make_oracle("lunar_lander")
    rl = RLEpisodes(
        padded,
        np.array([oracle.run(e).returns for e in episodes]),
        {"agent": "SAC", "seed": 0, "episodes_trained": 9, "episodes_kept": 3, "wall_s": 1.0,
         "mean_oracle_return_kept": 5.0, "mean_length_kept": 300.0,
         "settings": {"train_freq": 4}},
        np.array([len(e) for e in episodes]),
    )  # fmt: skip
    result = study_task(
        "lunar_lander", _tiny_lunar_ensemble(bags), bags, episodes=4, cells=3, rl=rl, n_boot=20
    )
    return {"result": result, "bags": bags, "rl": rl}


def test_study_task_scores_lunar_landers_families(lunar_result: dict[str, Any]) -> None:
    r = json.loads(json.dumps(lunar_result["result"]))  # JSON-ready
    assert list(r["families"]) == ["test", "random", "rare", "rl"]
    assert "scripted-pilot" in r["families"]["test"]["description"]
    assert r["families"]["random"]["n"] == r["families"]["rare"]["n"] == 4
    rl = lunar_result["rl"]
    assert r["families"]["rl"]["n"] == 3
    assert r["families"]["rl"]["steps"] == int(rl.lengths.sum())  # the padding is not scored
    for name, f in r["families"].items():
        assert len(r["samples"][name]["return_std"]) == f["n"]
        assert f["steps"] <= f["n"] * LUNAR_EPISODE_STEPS
        if name != "test":
            assert 0.0 <= f["auroc_return_std"] <= 1.0
    # the RL family's true returns are the oracle's on each episode's own length
    scale = r["label_scale"]
    assert r["families"]["rl"]["mean_true_return"] == pytest.approx(rl.returns.mean() / scale)
    assert r["rl"]["agent"] == "SAC"


def test_study_task_holds_the_least_visited_holdable_cells(lunar_result: dict[str, Any]) -> None:
    from spectator.training.datasets import split_indices

    v = lunar_result["result"]["visits"]
    bags = lunar_result["bags"]
    train = bags.subset(split_indices(len(bags), 0)[0]).valid_steps()[:, :2]
    grid, histogram = position_histogram(train, 20)
    assert v["x_range"] == list(grid.x_range) and v["y_range"] == list(grid.y_range)
    assert v["train_steps"] == len(train) and v["bins"] == 20
    mask = holdable_cells(grid)
    rare = [tuple(c) for c in v["rare_cells"]]
    assert len(rare) == 3 and all(mask[c] for c in rare)
    assert all(grid.bounds(c)[1] >= GROUND_CEILING - 1e-9 for c in rare)
    assert v["rare_cell_visits"] == [int(histogram[c]) for c in rare]
    others = [int(histogram[k]) for k in zip(*np.nonzero(mask), strict=True) if k not in rare]
    assert max(v["rare_cell_visits"]) <= min(others)
    assert v["holdable_cells"] == int(mask.sum())
    assert v["rare_cell_centres"] == [list(grid.centre(c)) for c in rare]
    assert 0.0 <= v["held_in_cell_fraction"] <= 1.0 and v["held_episodes"] == 4
    assert list(v["family_steps"]) == ["test", "random", "rare", "rl"]
    for f in v["family_steps"].values():
        assert 0.0 <= f["never_visited_fraction"] <= 1.0 and f["median_cell_visits"] >= 0


def test_the_page_renders_lunar_landers_families(
    lunar_result: dict[str, Any], tmp_path: Path
) -> None:
    results = tmp_path / "results"
    results.mkdir()
    (results / "lunar_lander.json").write_text(json.dumps(lunar_result["result"]))
    page = tmp_path / "docs" / "uncertainty.md"
    write_report(results, page, tmp_path / "docs")
    text = page.read_text()
    ood = text[
        text.index("<!-- BEGIN uncertainty-ood -->") : text.index("<!-- END uncertainty-ood")
    ]
    assert "**lunar_lander**" in ood
    for title in ("test bags (in distribution)", "random actions", "least-visited cells",
                  "oracle RL agent, late episodes"):  # fmt: skip
        assert f"| {title} |" in ood
    assert "Test bags only" not in ood
    assert "Position grid 20×20 over x" in ood and "at or above y = 0.5" in ood
    assert "RL agent: SAC on the oracle's reward" in ood and "one update every 4 steps" in ood
    assert "cells no training step visited" in ood and "random actions " in ood
    assert "- **Random actions** (lunar_lander)" in text
    assert "- **Least-visited cells** (lunar_lander)" in text
    assert (tmp_path / "docs" / "uncertainty-lunar_lander.png").exists()
    rows = write_summary_csv(results).read_text().splitlines()
    assert [row.split(",")[:2] for row in rows[1:]] == [
        ["lunar_lander", f] for f in ("test", "random", "rare", "rl")
    ]
