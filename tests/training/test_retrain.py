"""The parts of retraining a user relies on: the current version is found as the service finds
it, a published version never overwrites another, bags of different lengths combine, and
the demonstration's changed oracles change only what they say."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from experiments.changed_key import (
    EXTENDED_WIDTH,
    MOVED_TREASURE,
    NEW_ROOM,
    ExtendedKeyOracle,
    MovedKeyOracle,
    agent_rollouts,
    noisy_returns,
)
from spectator.cli import app as cli
from spectator.models import ModelConfig, build_model, read_checkpoint, save_checkpoint
from spectator.tasks.nav_layout import TREASURE
from spectator.tasks.nav_oracles import KeyOracle
from spectator.training.bags import Bags
from spectator.training.label_runs import SPLIT_RULE, split_of
from spectator.training.recipes import recipe_for
from spectator.training.retrain import (
    Gate,
    RetrainError,
    RetrainReport,
    _publish,
    concat_bags,
    fine_tune_config,
    latest_checkpoint,
    retrain_config,
)
from spectator.training.retrain_parts import read_labels_of_task
from spectator.training.task_retrain import LABEL_TEST_SPLIT

Counting = Callable[..., list[tuple[np.ndarray, np.ndarray]]]


def _model() -> torch.nn.Module:
    # nav2d size: the toy model's checkpoint header is 0x580 bytes, which models' pickle
    # sniffing mistakes for pickle magic (0x80, protocol 5); _publish works around it.
    torch.manual_seed(0)
    return build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))


def test_the_current_version_is_the_highest_by_metadata_not_by_path(tmp_path: Path) -> None:
    model = _model()
    save_checkpoint(model, tmp_path / "a" / "v1.safetensors", task="key")
    save_checkpoint(model, tmp_path / "b" / "anything.safetensors", task="key", version=3)
    save_checkpoint(model, tmp_path / ".hidden" / "v9.safetensors", task="key", version=9)
    save_checkpoint(model, tmp_path / "a" / "v7.safetensors", task="timer", version=7)
    (tmp_path / "a" / "broken.safetensors").write_bytes(b"not a checkpoint")
    current, versions = latest_checkpoint(tmp_path, "key-csc")
    assert current is not None and current.version == 3 and versions == [1, 3]
    assert latest_checkpoint(tmp_path, "moving-csc") == (None, [])


def test_publishing_never_overwrites_an_existing_version(tmp_path: Path) -> None:
    model = _model()
    path = _publish(model, tmp_path, "key-csc", 2, task="key")
    assert path == tmp_path / "key-csc" / "v2.safetensors"
    toy = build_model(ModelConfig.from_preset("csc", "toy", obs_names=("switch", "value")))
    padded = _publish(toy, tmp_path, "toggle_switch-csc", 1, task="toggle_switch")
    assert read_checkpoint(padded).metadata["version"] == 1  # loads, despite the sniffing
    first = path.read_bytes()
    with pytest.raises(RetrainError, match="appeared while retraining"):
        _publish(model, tmp_path, "key-csc", 2, task="key", seed=5)
    assert path.read_bytes() == first
    assert [p.name for p in (tmp_path / "key-csc").iterdir()] == ["v2.safetensors"]
    assert [p.name for p in (tmp_path / "toggle_switch-csc").iterdir()] == ["v1.safetensors"]
    assert read_checkpoint(path).metadata["version"] == 2


def test_bags_of_different_lengths_combine_padded() -> None:
    a = Bags(np.ones((2, 3, 2), np.float32), np.array([3, 2]), np.array([1.0, 2.0], np.float32))
    b = Bags(
        np.full((1, 5, 2), 2.0, np.float32),
        np.array([5]),
        np.array([3.0], np.float32),
        np.ones((1, 5), np.float32),
    )
    both = concat_bags([a, b])
    assert both.observations.shape == (3, 5, 2) and both.rewards is None
    np.testing.assert_array_equal(both.lengths, [3, 2, 5])
    np.testing.assert_array_equal(both.returns, [1.0, 2.0, 3.0])
    assert not both.observations[0, 3:].any() and (both.observations[2] == 2).all()


def test_the_gate_is_not_worse_with_optional_slack() -> None:
    gate = Gate("base_test_return_mse", 500, 1, 0.2, 0.21, 0.1, 0.22, True)
    assert "PASSED" in gate.describe() and "(1 + 0.1)" in gate.describe()
    strict = Gate("base_test_return_mse", 500, 1, 0.2, 0.21, 0.0, 0.2, False)
    assert "0.21 > current v1 0.2: REFUSED" in strict.describe()
    config = fine_tune_config("key", max_epochs=3)
    assert config.max_epochs == 3 and config.lr == pytest.approx(1e-3)


def test_a_retrain_config_is_the_recipe_or_the_gentler_one_with_overrides() -> None:
    assert retrain_config("key-csc", lr=None, seed=4) == fine_tune_config("key", seed=4)
    afresh = retrain_config("key-csc", from_scratch=True, max_epochs=2)
    assert afresh == recipe_for("key", max_epochs=2)
    # A name that is no built-in task's is a user task's: the default recipe, its batch size
    # following the number of training labels.
    assert retrain_config("nonsense-csc") == fine_tune_config("nonsense")
    assert retrain_config("mine-csc", from_scratch=True, labels=800).batch_size == 16
    assert fine_tune_config("mine", labels=2400).batch_size == 64


def test_a_report_prints_its_scores_and_writes_its_json(tmp_path: Path) -> None:
    gate = Gate("base_test_return_mse", 500, 1, 0.2, 0.21, 0.0, 0.2, False)
    metrics: dict[str, dict[str, float | None]] = {
        "current": {"base_test_return_mse": 0.2, "base_test_reward_mse": None},
        "candidate": {"base_test_return_mse": 0.21, "base_test_reward_mse": 0.01},
    }
    report = RetrainReport("key-csc", gate, False, None, None, 1, metrics, {"labels": 3})
    assert report.score_lines() == [
        "       v1: base_test_return_mse 0.2",
        "candidate: base_test_return_mse 0.21, base_test_reward_mse 0.01",
        gate.describe(),
    ]
    report.write(tmp_path / "reports" / "r.json")
    written = json.loads((tmp_path / "reports" / "r.json").read_text())
    assert written == report.as_dict() and written["gate"]["passed"] is False


def test_the_changed_oracles_change_only_what_they_say(rng: np.random.Generator) -> None:
    square = agent_rollouts(64, rng, goals=(TREASURE,), width=1.0)
    extended = ExtendedKeyOracle().run_batch(square)
    np.testing.assert_array_equal(extended.rewards, KeyOracle().run_batch(square).rewards)
    wide = agent_rollouts(256, rng, goals=(TREASURE, NEW_ROOM), width=EXTENDED_WIDTH)
    assert wide[..., 0].max() <= EXTENDED_WIDTH and (wide[..., 0] > 1.0).any()
    trace = ExtendedKeyOracle().run_batch(wide)
    room = NEW_ROOM.contains_batch(wide)
    assert (trace.rewards[room] == trace.hidden[..., 0][room]).all() and trace.rewards[room].any()
    one = ExtendedKeyOracle().run(wide[0])
    np.testing.assert_array_equal(one.rewards, trace.rewards[0])
    moved = MovedKeyOracle().run_batch(square).rewards
    assert not moved[TREASURE.contains_batch(square)].any()
    assert (moved[~MOVED_TREASURE.contains_batch(square)] == 0).all()
    labels = noisy_returns(trace.rewards.sum(1), np.random.default_rng(0))
    assert labels.shape == (256,) and 0.5 < np.std(labels - trace.rewards.sum(1)) < 5


def test_a_builtin_task_retrains_on_its_labels_of_either_form(
    label_store: Any, counting: Counting, rng: np.random.Generator
) -> None:
    label_store.add_model_labels("key-emb", counting(3, rng, obs_dim=2), prefix="m")
    label_store.add_episodes("key", counting(4, rng, obs_dim=2), prefix="e")
    labels = read_labels_of_task(label_store.url, "key-csc", "key")
    assert len(labels) == 7 and labels.model == "key-csc" and labels.obs_dim == 2
    assert labels.source_counts() == {"api": 3, "oracle": 4}
    assert len(read_labels_of_task(label_store.url, "key-csc", "key", ["api"])) == 3


@pytest.mark.slow
def test_a_user_task_retrain_gates_on_the_test_split_of_its_own_labels(
    label_store: Any, counting: Counting, rng: np.random.Generator, tmp_path: Path
) -> None:
    label_store.add_task("counting", 3)
    first = label_store.add_episodes("counting", counting(60, rng))
    models, url = tmp_path / "models", label_store.url
    trained = CliRunner().invoke(
        cli,
        [
            "train", "--task", "counting", "--model", "csc", "--labels", url,
            "--out", str(tmp_path / "runs"), "--max-epochs", "1", "--quiet",
            "--publish", str(models),
        ],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    more = label_store.add_episodes("counting", counting(40, rng), start=60)
    retrain = ["retrain", "--model", "counting-csc", "--labels", url, "--models", str(models)]
    result = CliRunner().invoke(
        cli,
        [*retrain, "--max-epochs", "2", "--tolerance", "1000", "--quiet",
         "--report", str(tmp_path / "report.json"), "--return-huber", "0.5"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    test_ids = [i for i in first + more if split_of(i) == "test"]
    assert any(split_of(i) == "test" for i in first)  # the earlier test labels gate it still
    assert f"gating on the {len(test_ids)} of the test split" in result.output
    gate_line = f"gate (label_test_return_mse, {len(test_ids)} {LABEL_TEST_SPLIT}): candidate"
    assert gate_line in result.output and "sha256(episode_id) 80/10/10" in gate_line
    assert "published counting-csc v2" in result.output
    report = json.loads((tmp_path / "report.json").read_text())
    gate = report["gate"]
    assert gate["metric"] == "label_test_return_mse" and gate["bags"] == len(test_ids)
    assert gate["split"] == LABEL_TEST_SPLIT and gate["current_version"] == 1
    assert report["data"]["split"] == SPLIT_RULE and report["data"]["labels"] == 100
    assert set(report["metrics"]["current"]) == {"label_val_return_mse", "label_test_return_mse"}
    shipped = read_checkpoint(models / "counting-csc" / "v2.safetensors").metadata
    assert shipped["gate"]["split"] == LABEL_TEST_SPLIT
    assert shipped["retrain"]["parent_version"] == 1
    assert shipped["training"]["batch_size"] == fine_tune_config("counting", labels=80).batch_size
    assert shipped["training"]["return_huber"] == 0.5  # the retrain's own option

    refused = CliRunner().invoke(cli, [*retrain, "--base-dataset", "x.npz", "--quiet"])
    assert refused.exit_code == 2 and "has no base data" in refused.output
