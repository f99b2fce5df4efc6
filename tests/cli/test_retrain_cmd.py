"""``spectator retrain``: what stops it before training is a message and exit status 2, and
its default models folder is the shipped checkpoints from any working directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from spectator.cli import app

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def test_a_task_that_is_neither_built_in_nor_stored_exits_2_naming_the_known_ones(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    (tmp_path / "labels.sqlite").touch()  # an empty database
    command = ["retrain", "--model", "nonsense-csc", "--models", str(tmp_path), "--labels", url]
    result = runner.invoke(app, [*command, "--from-scratch", "--quiet"])
    assert result.exit_code == 2
    assert "unknown task 'nonsense'" in result.output and "key" in result.output


def test_no_current_checkpoint_exits_2_and_says_what_to_do(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    command = ["retrain", "--model", "key-csc", "--models", str(tmp_path), "--labels", url]
    result = runner.invoke(app, [*command, "--quiet"])
    assert result.exit_code == 2
    assert "no checkpoint of key-csc" in result.output and "--from-scratch" in result.output
    assert not (tmp_path / "labels.sqlite").exists()


def test_an_unknown_architecture_exits_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["retrain", "--model", "key-gru", "--models", str(tmp_path)])
    assert result.exit_code == 2 and "the architecture must be one of" in result.output


def test_the_default_models_folder_is_ours_from_a_folder_with_its_own_models(
    tmp_path: Path,
) -> None:
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "__init__.py").write_text("")
    code = "from spectator.cli.retrain_cmd import _default_models_dir as d; print(d())"
    env = {k: v for k, v in os.environ.items() if k != "SPECTATOR_MODELS_DIR"}
    found = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()) == (ROOT / "models" / "checkpoints").resolve()


def test_an_ensemble_is_refused_with_what_to_do_instead(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["retrain", "--model", "key-ens-csc", "--models", str(tmp_path), "--dry-run"]
    )
    assert result.exit_code == 2, result.output
    assert "is an ensemble" in result.output and "spectator models ensemble" in result.output
