"""Training hyperparameters per task: :data:`RECIPES` and :func:`recipe_for`.

The paper trained one bag per step (batch size 1) for 150–250 epochs (seed tables A1, A7,
A12). We train padded batches; DESIGN §6 measured batch 64 / lr 1e-3 close to the paper on
Timer and Key. A recipe may be overridden per run from the command line.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from training.mil_training import TrainConfig

__all__ = ["RECIPES", "recipe_for"]

# Measured on Timer CSC (seeds 0–3, one core each, two jobs): batch 32 with lr 3e-3 decayed
# by a cosine to 2 % escaped the predict-the-mean plateau where batch 64 / lr 2e-3 had not
# after 40 epochs, and batch 16 learnt more slowly per second. Early stopping still guards.
_NAV = TrainConfig(lr=3e-3, batch_size=32, max_epochs=150, patience=40, min_lr_ratio=0.02)
_TOY = TrainConfig(lr=3e-3, batch_size=32, max_epochs=150, patience=40, min_lr_ratio=0.02)

RECIPES: dict[str, TrainConfig] = {
    "toggle_switch": _TOY,
    "push_switch": _TOY,
    "dial": _TOY,
    "timer": _NAV,
    "moving": _NAV,
    "key": replace(_NAV, max_epochs=100),
    "charger": _NAV,
    # ≈12 s an epoch over ~7,800 bags of up to 500 steps (DESIGN §6): 100 epochs ≈ 20 min.
    "lunar_lander": TrainConfig(
        lr=1e-3, batch_size=32, max_epochs=100, patience=25, min_lr_ratio=0.05
    ),
}


def recipe_for(task: str, **overrides: Any) -> TrainConfig:
    """The task's recipe with any non-``None`` overrides applied."""
    try:
        base = RECIPES[task]
    except KeyError:
        raise KeyError(
            f"no training recipe for task {task!r}: known {', '.join(RECIPES)}"
        ) from None
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
