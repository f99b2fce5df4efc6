"""The label-noise table: noise 0 is the main runs' one-start figure, noisy runs as they are."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.label_noise import noise_table


def _run(path: Path, reward: float, starts: list[float] | None = None) -> None:
    path.mkdir(parents=True)
    metrics: dict[str, object] = {"test_reward_mse": reward}
    if starts is not None:
        metrics["starts"] = [{"seed": k, "test_reward_mse": r} for k, r in enumerate(starts)]
    (path / "metrics.json").write_text(json.dumps(metrics))


def test_noise_zero_reads_start_zero_of_a_multi_start_run(tmp_path: Path) -> None:
    csc = tmp_path / "timer" / "csc"
    _run(csc / "r00", 0.01, starts=[0.30, 0.01, 0.05])  # kept start 1; one start gave 0.30
    _run(csc / "r01", 0.02)  # a one-start run
    _run(csc / "r02", 0.04, starts=[0.06, 0.04])  # an old record without test figures...
    del_figures = json.loads((csc / "r02" / "metrics.json").read_text())
    del del_figures["starts"][0]["test_reward_mse"]  # ...falls back to the run's own
    (csc / "r02" / "metrics.json").write_text(json.dumps(del_figures))
    _run(csc / "noise0.1" / "r00", 0.5)
    _run(csc / "noise0.1" / "r01", 0.7)

    table = noise_table(tmp_path)["timer"]
    mean, _, n = table[0.0]
    assert n == 3 and mean == pytest.approx((0.30 + 0.02 + 0.04) / 3)
    assert table[0.1][0] == pytest.approx(0.6) and table[0.1][2] == 2


def test_the_page_says_when_noise_levels_were_trained_with_different_recipes(
    tmp_path: Path,
) -> None:
    from experiments.label_noise import recipe_note
    from spectator.models import ModelConfig, build_model, save_checkpoint

    model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
    for sub, epochs in (("r00", 300), ("noise0.1/r00", 150), ("noise0.2/r00", 150)):
        save_checkpoint(
            model, tmp_path / "timer" / "csc" / sub / "model.safetensors", task="timer",
            training={"lr": 0.003, "max_epochs": epochs, "seed": 0},
        )  # fmt: skip
    assert (
        recipe_note(tmp_path, "timer") == "noise 0: max_epochs 300; noise 0.1, 0.2: max_epochs 150"
    )
    save_checkpoint(
        model, tmp_path / "timer" / "csc" / "r00" / "model.safetensors", task="timer",
        training={"lr": 0.003, "max_epochs": 150, "seed": 5},
    )  # fmt: skip
    assert recipe_note(tmp_path, "timer") is None  # seeds differ, recipes do not
