"""``spectator data generate`` and ``spectator data describe`` through typer's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spectator.cli import app
from spectator.training.datasets import load_dataset

runner = CliRunner()


def _run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_generate_then_describe(tmp_path: Path) -> None:
    out = tmp_path / "key.npz"
    code, stdout, _ = _run(
        "data", "generate", "key", "--bags", "40", "--seed", "3", "--out", str(out), "-q"
    )
    assert code == 0, stdout
    assert "40 bags" in stdout and out.exists() and (tmp_path / "key.json").exists()
    assert json.loads((tmp_path / "key.json").read_text())["seed"] == 3
    code, stdout, _ = _run("data", "describe", str(out))
    assert code == 0
    assert "no_key" in stdout and "treasure" in stdout and "returns" in stdout
    code, stdout, _ = _run("data", "describe", str(out), "--json")
    assert json.loads(stdout)["class_histogram"] == {
        "key_no_treasure": 10,
        "no_key": 10,
        "treasure": 20,
    }


def test_same_seed_same_file_contents(tmp_path: Path) -> None:
    for name in ("a", "b"):
        code, *_ = _run(
            "data",
            "generate",
            "dial",
            "-n",
            "30",
            "-s",
            "9",
            "-o",
            str(tmp_path / f"{name}.npz"),
            "-q",
        )
        assert code == 0
    a, b = load_dataset(tmp_path / "a.npz"), load_dataset(tmp_path / "b.npz")
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.returns, b.returns)


def test_default_output_is_data_task_npz(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, stdout, _ = _run("data", "generate", "toggle_switch", "--bags", "12", "--quiet")
    assert code == 0, stdout
    assert (tmp_path / "data" / "toggle_switch.npz").exists()


def _one_line_error(code: int, stdout: str, stderr: str, needle: str) -> None:
    assert code == 2
    assert "Traceback" not in stdout + stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], stderr


def test_bad_arguments_get_one_clear_line(tmp_path: Path) -> None:
    _one_line_error(
        *_run("data", "generate", "foo"), "unknown task 'foo': choose one of toggle_switch"
    )
    _one_line_error(*_run("data", "generate", "key", "--bags", "0"), "--bags must be a positive")
    _one_line_error(*_run("data", "generate", "key", "--bags", "-5"), "--bags must be a positive")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _one_line_error(
        *_run("data", "generate", "key", "-o", str(blocker / "key.npz")), "cannot write"
    )
    _one_line_error(
        *_run("data", "generate", "key", "-o", str(tmp_path / "key.csv")), "must name a .npz"
    )
    _one_line_error(*_run("data", "generate", "key", "--text-variant"), "toy tasks only")


def test_describe_a_missing_file_says_how_to_make_one(tmp_path: Path) -> None:
    code, stdout, stderr = _run("data", "describe", str(tmp_path / "nope.npz"))
    assert code == 1 and "Traceback" not in stdout + stderr
    assert "spectator data generate" in stderr


def test_help_explains_the_verbs() -> None:
    code, stdout, _ = _run("data", "generate", "--help")
    assert code == 0
    for phrase in ("lunar_lander", "--bags", "--seed", "--out", "sidecar", "data/<task>.npz"):
        assert phrase in stdout
