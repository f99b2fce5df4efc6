"""Shared fixtures of the experiments tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture
def nav_checkpoint(tmp_path: Path) -> Callable[[str], Path]:
    """``nav_checkpoint(task)`` → an untrained CSC checkpoint of a 2D task (observes x, y),
    saved as ``<tmp>/<task>-csc/v1.safetensors``."""
    from spectator.models import ModelConfig, build_model, save_checkpoint

    def make(task: str) -> Path:
        path = tmp_path / f"{task}-csc" / "v1.safetensors"
        path.parent.mkdir()
        model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
        save_checkpoint(model, path, task=task, seed=0)
        return path

    return make
