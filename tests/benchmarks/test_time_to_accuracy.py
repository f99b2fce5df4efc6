"""benchmarks/time_to_accuracy.py: when a run counts as having reached its accuracy."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import time_to_accuracy
from spectator.training.datasets import generate_dataset
from spectator.training.datasets.dataset import save_dataset
from spectator.training.recipes import RECIPES


@pytest.fixture
def tiny_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A 120-bag Key dataset at data/key.npz in a scratch directory, a 4-epoch recipe."""
    save_dataset(generate_dataset("key", 120, seed=3), tmp_path / "data" / "key.npz")
    monkeypatch.chdir(tmp_path)
    short = replace(RECIPES["key"], max_epochs=4, patience=10)
    monkeypatch.setattr(time_to_accuracy, "recipe_for", lambda task, arch: short)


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
    text = time_to_accuracy.section([outcome], (0.0, 0.0, 0.0))
    assert "| key | 0 |" in text and "120 met" in text


@pytest.mark.usefixtures("tiny_key")
def test_bars_nobody_meets_are_never_reached(monkeypatch: pytest.MonkeyPatch) -> None:
    _bars(monkeypatch, (0.0, 0.0))
    outcome = time_to_accuracy.run("key", 0)
    assert outcome.reached_s is None and outcome.reached_epoch is None
    assert outcome.final_reward_mse > 0
    assert "| never |" in time_to_accuracy.section([outcome], (0.0, 0.0, 0.0))
    assert "120 missed" in time_to_accuracy.section([outcome], (0.0, 0.0, 0.0))
