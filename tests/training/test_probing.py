"""``spectator probe`` on untrained checkpoints: the pictures are drawn from real arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spectator.cli import app
from spectator.models import ModelConfig, build_model, save_checkpoint
from spectator.tasks.probe_paths import PROBES, walk
from spectator.tasks.registry import get_task
from spectator.training.probing import GRID, hidden_probes, reward_maps

runner = CliRunner()


def _checkpoint(tmp_path: Path, task: str, arch: str = "csc") -> Path:
    spec = get_task(task)
    config = ModelConfig.from_preset(
        arch, spec.preset, obs_names=spec.obs_names, label_scale=spec.label_scale
    )  # type: ignore[arg-type]
    path = tmp_path / f"{task}-{arch}.safetensors"
    save_checkpoint(build_model(config), path, task=task)
    return path


def test_walk_moves_like_the_simulator() -> None:
    path = walk((0.15, 0.5), [(0.5, 0.8, 3)], total=20)
    assert path.shape == (20, 2)
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    assert steps.max() <= 0.1 + 1e-6
    np.testing.assert_allclose(path[-1], [0.5, 0.8], atol=1e-6)


@pytest.mark.parametrize("task", sorted(PROBES))
def test_probes_and_maps_have_the_right_shapes(task: str, tmp_path: Path) -> None:
    from spectator.models import load_checkpoint

    model = load_checkpoint(_checkpoint(tmp_path, task)).model
    for grid, _ in reward_maps(model, task).values():
        assert grid.shape == (GRID, GRID) and np.isfinite(grid).all()
    for data in hidden_probes(model, task).values():
        T = len(data["states"])
        assert data["hidden"].shape == (T, 2)
        assert data["reward"].shape == data["oracle"].shape == (T,)
    # The oracle sees what the probes are for: the optimal Key probe earns reward.
    if task == "key":
        assert hidden_probes(model, task)["optimal left"]["oracle"].sum() > 50


@pytest.mark.slow
def test_probe_command_writes_pngs(tmp_path: Path) -> None:
    path = _checkpoint(tmp_path, "key")
    result = runner.invoke(
        app, ["probe", "--task", "key", "--checkpoint", str(path), "--out", str(tmp_path / "p")]
    )
    assert result.exit_code == 0, result.output
    for suffix in ("rewards", "hidden"):
        png = tmp_path / "p" / f"key-csc-{suffix}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_probe_refuses_a_model_without_hidden_state(tmp_path: Path) -> None:
    path = _checkpoint(tmp_path, "key", arch="isnn")
    result = runner.invoke(app, ["probe", "--task", "key", "--checkpoint", str(path)])
    assert result.exit_code == 2 and "no 2-d hidden state" in result.output
