"""benchmarks/time_to_accuracy.py: when a run counts as having reached its accuracy."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import time_to_accuracy
from spectator.training.datasets import generate_dataset
from spectator.training.datasets.dataset import save_dataset
from spectator.training.mil_training import TrainConfig
from spectator.training.recipes import RECIPES


@pytest.fixture
def tiny_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A 120-bag Key dataset at data/key.npz in a scratch directory, a 4-epoch recipe."""
    save_dataset(generate_dataset("key", 120, seed=3), tmp_path / "data" / "key.npz")
    monkeypatch.chdir(tmp_path)
    short = replace(RECIPES["key"], max_epochs=4, patience=10)
    monkeypatch.setattr(time_to_accuracy, "recipe_for", _as_recipe_for(short))


def _as_recipe_for(recipe: TrainConfig) -> Callable[..., TrainConfig]:
    """A stand-in for recipe_for that returns ``recipe`` with any non-None overrides."""

    def recipe_for(task: str, arch: str, **overrides: object) -> TrainConfig:
        return replace(recipe, **{k: v for k, v in overrides.items() if v is not None})

    return recipe_for


def _bars(monkeypatch: pytest.MonkeyPatch, bars: tuple[float, float]) -> None:
    figures = {"return": (bars[0], 0.0), "reward": (bars[1], 0.0)}
    monkeypatch.setitem(time_to_accuracy.PAPER_MSE, "key", {"csc": figures})


@pytest.mark.usefixtures("tiny_key")
def test_bars_anyone_meets_are_reached_at_the_first_epoch(monkeypatch: pytest.MonkeyPatch) -> None:
    _bars(monkeypatch, (float("inf"), float("inf")))
    outcome = time_to_accuracy.run("key", 0)
    assert outcome.reached_epoch == 1
    assert outcome.reached_s is not None and 0 < outcome.reached_s <= outcome.total_s
    assert outcome.epochs == 4
    text = time_to_accuracy.section([outcome])
    assert "| key | 0 |" in text and "120 met" in text


@pytest.mark.usefixtures("tiny_key")
def test_bars_nobody_meets_are_never_reached(monkeypatch: pytest.MonkeyPatch) -> None:
    _bars(monkeypatch, (0.0, 0.0))
    outcome = time_to_accuracy.run("key", 0)
    assert outcome.reached_s is None and outcome.reached_epoch is None
    assert outcome.final_reward_mse > 0
    text = time_to_accuracy.section([outcome])
    assert "| never |" in text and "120 missed" in text


def test_outcomes_are_kept_and_read_back(tmp_path: Path) -> None:
    one = time_to_accuracy.Outcome("timer", 1, None, None, 5.0, 3, 0.5, 0.1, (0.6, 0.07), "m1")
    two = time_to_accuracy.Outcome("timer", 0, 4.0, 2, 6.0, 3, 0.4, 0.05, (0.6, 0.07), "m0")
    lunar = time_to_accuracy.Outcome(
        "lunar_lander", 0, 500.0, 9, 900.0, 20, 1.0, 2e-4, (1.3, 2.4e-4)
    )
    for o in (one, two, lunar):
        time_to_accuracy.save(o, tmp_path)
    back = time_to_accuracy.saved(tmp_path)
    assert back == [two, one, lunar]
    text = time_to_accuracy.section(back)
    assert "600 met" in text and "- timer, seed 1: m1" in text


@pytest.mark.usefixtures("tiny_key")
def test_a_start_alone_is_one_member_of_the_run(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """``--start j`` trains the recipe's start j alone: one member, the same seed, so the
    same model as that start in the run with every start (to float rounding: the stacked
    products of one and two members round differently)."""
    two = replace(RECIPES["key"], max_epochs=3, patience=10, restarts=2)
    monkeypatch.setattr(time_to_accuracy, "recipe_for", _as_recipe_for(two))
    _bars(monkeypatch, (float("inf"), float("inf")))
    both = time_to_accuracy.run("key", 0)
    assert both.epochs == 6 and both.start is None and both.reached_by in (0, 1)
    alone = [time_to_accuracy.run("key", 0, start=j) for j in (0, 1)]
    assert [o.epochs for o in alone] == [3, 3] and [o.start for o in alone] == [0, 1]
    assert [o.reached_by for o in alone] == [0, 1]
    # The run keeps the start with the better validation figure; alone, that start ends the same.
    kept = [o for o in alone if o.final_return_mse == pytest.approx(both.final_return_mse)]
    assert len(kept) == 1
    assert kept[0].final_reward_mse == pytest.approx(both.final_reward_mse, rel=1e-4)
    with pytest.raises(ValueError, match="no start 2"):
        time_to_accuracy.run("key", 0, start=2)
    paths = [time_to_accuracy.save(o, tmp_path).name for o in (both, *alone)]
    assert paths == ["key-s0.json", "key-s0-start0.json", "key-s0-start1.json"]
    text = time_to_accuracy.section(time_to_accuracy.saved(tmp_path))
    assert "| 2 together (start " in text and "| start 0 alone |" in text
    assert "| start 1 alone |" in text


def test_the_page_says_where_a_start_alone_ended_otherwise() -> None:
    both = time_to_accuracy.Outcome(
        "moving", 0, 300.0, 93, 900.0, 574, 2.8, 0.017, (5.3, 0.026), reached_by=1
    )
    alone = time_to_accuracy.Outcome(
        "moving", 0, None, None, 550.0, 300, 4.0, 0.044, (5.3, 0.026), start=1
    )
    other = time_to_accuracy.Outcome(
        "moving", 0, 280.0, 138, 500.0, 252, 3.3, 0.019, (5.3, 0.026), start=0
    )
    text = time_to_accuracy.section([both, other, alone])
    assert "start 1 reached the bars at epoch 93 in the run with every start, alone never" in text
    assert "start 0 reached" not in text  # start 0 did not reach in the run with both
    assert "- moving, seed 0, start 1 alone: " in text
    same = replace(alone, reached_s=300.0, reached_epoch=93)
    assert "alone never" not in time_to_accuracy.section([both, same])


@pytest.mark.usefixtures("tiny_key")
def test_another_batch_size_and_lr_are_kept_apart_from_the_recipes_run(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _bars(monkeypatch, (float("inf"), float("inf")))
    recipe = time_to_accuracy.run("key", 0)
    other = time_to_accuracy.run("key", 0, batch_size=8, lr=0.01)
    same = time_to_accuracy.run("key", 0, batch_size=RECIPES["key"].batch_size)
    assert (recipe.batch_size, recipe.lr, recipe.overridden) == (32, RECIPES["key"].lr, False)
    assert (other.batch_size, other.lr, other.overridden) == (8, 0.01, True)
    assert not same.overridden and same.final_reward_mse == recipe.final_reward_mse
    assert other.final_reward_mse != recipe.final_reward_mse  # it trained otherwise
    names = [time_to_accuracy.save(o, tmp_path).name for o in (recipe, other)]
    assert names == ["key-s0.json", "key-s0-b8-lr0.01.json"]
    text = time_to_accuracy.section(time_to_accuracy.saved(tmp_path))
    assert "| 32 / 0.003 |" in text and "| 8 / 0.01 (not the recipe's) |" in text
    assert "- key, seed 0, batch 8, lr 0.01: " in text
