"""``python -m experiments.rl``: its help, its error messages, and a tiny run that is
then skipped."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from experiments.rl.rl_cmd import app

runner = CliRunner()


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    # As a run does (run_experiment trains on one torch thread); two threads on a busy two-core
    # machine made a handful of SAC updates take seconds.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _plain(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def test_help_lists_the_reward_sources() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    out = _plain(result.output)
    for word in ("--task", "--reward", "--via", "--url", "--episodes", "--seeds", "--out"):
        assert word in out
    for reward in ("oracle-no-hidden", "csc", "ins", "emb", "isnn"):
        assert reward in out


def test_the_library_command_line_has_no_rl_verb() -> None:
    from spectator.cli import app as spectator_app

    assert " rl " not in _plain(runner.invoke(spectator_app, ["--help"]).output)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "chess"], "unknown task 'chess': choose one of"),
        (["--task", "dial"], "the dial task is a toy bag dataset with no environment"),
        (["--task", "key", "--reward", "oracles"], "unknown reward 'oracles': choose one of"),
        (["--task", "key", "--via", "grpc"], "--via must be local or http, got 'grpc'"),
        (
            ["--task", "key", "--checkpoint", "nowhere/key.safetensors"],
            "no checkpoint at nowhere/key.safetensors",
        ),
    ],
)
def test_mistakes_exit_2_with_what_to_change(args: list[str], message: str) -> None:
    result = runner.invoke(app, [*args])
    assert result.exit_code == 2
    assert message in _plain(result.output)


def test_a_missing_shipped_checkpoint_says_what_to_pass(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from spectator import models

    monkeypatch.setattr(models, "__file__", str(tmp_path / "models" / "__init__.py"))
    result = runner.invoke(app, ["--task", "timer", "--reward", "ins"])
    assert result.exit_code == 2
    assert "no shipped timer-ins checkpoint" in _plain(result.output)
    assert "--checkpoint" in _plain(result.output)


def test_a_tiny_run_prints_its_result_and_is_skipped_when_rerun(tmp_path: Path) -> None:
    args = ["--task", "timer", "--reward", "oracle", "--episodes", "2", "--seeds", "2"]
    args += ["--out", str(tmp_path), "--quiet"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    assert "timer/oracle/s00: final oracle return" in first.output
    assert "timer/oracle/s01: final oracle return" in first.output
    assert "(mean ± SEM over 2 seeds)" in first.output
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert again.output.count("skipped") == 2


def test_an_unreachable_service_exits_1_saying_so(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["--task", "key", "--via", "http", "--url", f"http://127.0.0.1:{port}"]
    result = runner.invoke(app, [*args, "--episodes", "1", "--seeds", "1", "--out", str(tmp_path)])
    assert result.exit_code == 1
    out = _plain(result.output)
    assert "the reward service failed" in out and "is the server running" in out


def test_a_finished_run_with_other_observation_settings_is_not_taken_for_this_one(
    tmp_path: Path,
) -> None:
    args = ["--task", "timer", "--reward", "oracle", "--episodes", "1", "--seeds", "1"]
    args += ["--out", str(tmp_path), "--quiet"]
    assert runner.invoke(app, args).exit_code == 0
    result = runner.invoke(app, [*args, "--normalize-obs"])
    assert result.exit_code == 2
    assert "normalize_obs: False there, True here" in _plain(result.output)
    assert "own --out" in _plain(result.output)
    normalised = runner.invoke(app, [*args[:-3], "--out", str(tmp_path / "n"), "--normalize-obs"])
    assert normalised.exit_code == 0, normalised.output
