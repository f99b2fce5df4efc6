"""``spectator models show`` and ``spectator --help``."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from spectator.cli import app
from spectator.models import ModelConfig, build_model, save_checkpoint

runner = CliRunner()


def test_help_lists_the_verbs() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "models" in result.output


def test_models_show_prints_the_metadata(tmp_path: Path) -> None:
    path = tmp_path / "key-csc.safetensors"
    model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
    save_checkpoint(model, path, task="key", version=2, seed=4, metrics={"test_reward_mse": 0.5})
    result = runner.invoke(app, ["models", "show", str(path)])
    assert result.exit_code == 0, result.output
    assert "key-csc" in result.output
    assert "5,285" in result.output
    assert "[x, y]" in result.output
    assert "verified" in result.output
    as_json = runner.invoke(app, ["models", "show", str(path), "--json"])
    assert json.loads(as_json.output)["version"] == 2


def test_models_show_refuses_a_tampered_file(tmp_path: Path) -> None:
    path = tmp_path / "m.safetensors"
    save_checkpoint(build_model(ModelConfig.from_preset("ins", "toy")), path, task="dial")
    blob = bytearray(path.read_bytes())
    blob[-1] ^= 0xFF
    path.write_bytes(bytes(blob))
    result = runner.invoke(app, ["models", "show", str(path)])
    assert result.exit_code == 1
    assert "integrity check" in result.output


def test_models_show_refuses_a_pickle(tmp_path: Path) -> None:
    path = tmp_path / "m.pkl"
    path.write_bytes(b"\x80\x04K\x01.")
    result = runner.invoke(app, ["models", "show", str(path)])
    assert result.exit_code == 1
    assert "pickle" in result.output
