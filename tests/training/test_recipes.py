"""The per-task recipes and the rules that derive the baselines' recipes from them."""

from __future__ import annotations

import pytest

from spectator.training.recipes import (
    BASELINE_EPOCHS,
    BASELINE_MAX_EPOCHS,
    BASELINE_OVERRIDES,
    RECIPES,
    USER_TASK_RECIPE,
    baseline_recipe,
    recipe_for,
)


def test_csc_trains_its_task_recipe() -> None:
    for task, recipe in RECIPES.items():
        assert recipe_for(task, "csc") == recipe


@pytest.mark.parametrize("arch", ["isnn", "emb", "ins"])
def test_baselines_are_capped_and_longer_on_the_long_tasks(arch: str) -> None:
    for task, recipe in RECIPES.items():
        if "max_epochs" in BASELINE_OVERRIDES.get((task, arch), {}):
            continue
        cap = BASELINE_EPOCHS.get(task, BASELINE_MAX_EPOCHS)
        assert recipe_for(task, arch).max_epochs == min(recipe.max_epochs, cap)
    assert recipe_for("moving", "emb").max_epochs == 150 < RECIPES["moving"].max_epochs
    assert recipe_for("dial", "ins").max_epochs == 150 > recipe_for("key", arch).max_epochs


def test_an_override_may_lift_a_baseline_above_the_cap() -> None:
    assert recipe_for("moving", "ins").max_epochs == 500 > RECIPES["moving"].max_epochs
    assert recipe_for("moving", "ins").restarts == 1 < RECIPES["moving"].restarts
    dial_emb = recipe_for("dial", "emb")
    assert (dial_emb.lr, dial_emb.max_epochs, dial_emb.patience) == (1e-2, 300, 60)
    assert recipe_for("dial", "ins").lr == RECIPES["dial"].lr


def test_a_baseline_override_applies_to_that_architecture_only() -> None:
    assert recipe_for("toggle_switch", "isnn").encoder_active == 0.5
    assert (
        recipe_for("toggle_switch", "emb").encoder_active == RECIPES["toggle_switch"].encoder_active
    )
    assert recipe_for("toggle_switch", "csc").encoder_active == 0.9
    for (task, arch), fields in BASELINE_OVERRIDES.items():
        recipe = recipe_for(task, arch)
        assert all(getattr(recipe, k) == v for k, v in fields.items())


def test_explicit_overrides_win_and_none_is_ignored() -> None:
    assert recipe_for("toggle_switch", "isnn", encoder_active=0.7).encoder_active == 0.7
    assert recipe_for("dial", "emb", max_epochs=5, lr=None).max_epochs == 5
    assert recipe_for("dial", "ins", lr=None).lr == RECIPES["dial"].lr
    assert recipe_for("dial", "emb", lr=None).lr == 1e-2


def test_a_task_that_is_not_built_in_gets_the_user_task_recipe() -> None:
    assert recipe_for("nope") == USER_TASK_RECIPE == recipe_for("nope", "ins")
    small, large = recipe_for("nope", labels=240), recipe_for("nope", labels=24_000, lr=0.01)
    assert (small.batch_size, large.batch_size, large.lr) == (8, 128, 0.01)
    assert small.max_epochs == large.max_epochs == USER_TASK_RECIPE.max_epochs


def test_the_recipe_table_shows_the_shared_baseline_recipe_and_lists_overrides() -> None:
    from experiments.results_table import recipes_markdown

    table = recipes_markdown()
    row = "| Moving | 0.00424 / 0.003 | 64 / 32 | 300 / 150 | 40 | 0.02 × lr | torch default |"
    assert row in table  # Moving's baselines keep the batch and lr they were trained with
    assert "| Timer | 0.003 | 32 | 300 / 100 |" in table  # one figure where they agree
    assert "Moving, Instance Space LSTM: epochs 500 (instead of the above)." in table
    assert "Dial, Embedding Space LSTM: lr 0.01, epochs 300, patience 60" in table
    assert baseline_recipe("moving") == recipe_for("moving", "emb") != recipe_for("moving", "ins")


def test_movings_baselines_keep_the_batch_and_lr_they_were_trained_with() -> None:
    assert (RECIPES["moving"].batch_size, RECIPES["moving"].lr) == (64, 4.24e-3)
    for arch in ("isnn", "emb", "ins"):
        recipe = recipe_for("moving", arch)
        assert (recipe.batch_size, recipe.lr) == (32, 3e-3)
    assert recipe_for("moving", "emb", lr=1e-2).lr == 1e-2  # an explicit override still wins
    assert recipe_for("key", "emb").batch_size == RECIPES["key"].batch_size
