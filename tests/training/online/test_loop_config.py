"""A loop that cannot run says why before it starts: options, a resumed folder's settings,
and the command line's exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from loop_helpers import FlashEnv, flash_return, small_config
from typer.testing import CliRunner

from spectator.cli import app
from spectator.training.online import (
    LoopConfig,
    LoopConfigError,
    LoopState,
    OnlineLoop,
    OracleLabeller,
)
from spectator.training.online.loop import default_env_factory, default_labeller


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"task": "Key"}, "lower-case"),
        ({"task": "dial"}, "no environment"),
        ({"arch": "lstm"}, "--arch 'lstm'"),
        ({"kind": "stars"}, "--kind 'stars'"),
        ({"algo": "a2c"}, "--algo 'a2c'"),
        ({"labeller": "callback"}, "needs --callback URL"),
        ({"callback_url": "http://x"}, "is for --labeller callback"),
        ({"budget": 0}, "--budget 0: must be at least 1"),
        ({"labels_per_round": 101}, "at most 100"),
        ({"retrain_every": 2000}, "no retrain would ever start"),
        ({"task": "key", "algo": "sac"}, "discrete actions"),
        ({"models_dir": Path("m")}, "give --server URL too"),
        ({"server": "http://127.0.0.1:1"}, "needs --models DIR and --labels URL"),
        ({"server": "127.0.0.1:1"}, "http:// URL"),
        ({"noise": "gaussian:x"}, "must be numbers"),
        ({"strategy": "best"}, "--strategy 'best'"),
    ],
)
def test_bad_settings_are_refused_with_the_option_named(
    tmp_path: Path, changes: dict[str, object], message: str
) -> None:
    options = {"task": "key", "directory": tmp_path, **changes}
    with pytest.raises(LoopConfigError, match=message):
        LoopConfig(**options).check()  # type: ignore[arg-type]


def test_a_user_task_needs_its_environment_and_its_return(tmp_path: Path) -> None:
    config = LoopConfig(task="flash", directory=tmp_path)
    with pytest.raises(LoopConfigError, match="give its environment with --env"):
        default_env_factory(config)
    with pytest.raises(LoopConfigError, match="--return-fn module:function"):
        default_labeller(config)
    with pytest.raises(LoopConfigError, match="--return-fn 'nowhere:f'"):
        default_labeller(LoopConfig(task="flash", directory=tmp_path, return_fn="nowhere:f"))
    found = default_labeller(
        LoopConfig(task="flash", directory=tmp_path, return_fn="loop_helpers:flash_return")
    )
    assert found.answer is not None


def test_resuming_with_other_settings_is_refused(tmp_path: Path) -> None:
    config = small_config(tmp_path)
    state = LoopState(config=config.as_record(), loop_id="t0")
    tmp_path.mkdir(exist_ok=True)
    state.save(tmp_path / "state.json")
    other = small_config(tmp_path, kind="preference", env_steps=999)
    labeller = OracleLabeller(flash_return, "preference")
    loop = OnlineLoop(other, env_fn=FlashEnv, labeller=labeller, echo=None)
    with pytest.raises(LoopConfigError, match=r"kind: 'return' → 'preference'"):
        loop.run()


def test_the_command_line_refuses_with_exit_status_2(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["loop", "--task", "key", "--dir", str(tmp_path), "--budget", "0"])
    assert result.exit_code == 2
    assert "--budget 0: must be at least 1" in result.output
    result = runner.invoke(
        app, ["loop", "--task", "flash", "--dir", str(tmp_path / "u"), "--labeller", "people"]
    )
    assert result.exit_code == 2
    assert "give its environment with --env" in result.output
    assert not (tmp_path / "u" / "state.json").exists()
    helped = runner.invoke(app, ["loop", "--help"])
    assert helped.exit_code == 0 and "--retrain-every" in helped.output
