"""``spectator train --labels``: a task's stored labels (user or built-in task, either label
form) split by a hash of episode_id that never moves an episode, a model sized from D,
publishing as <task>-<arch>, and every way it cannot start as one line and exit status 2."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from spectator.cli import app
from spectator.models import load_checkpoint
from spectator.training.datasets import Dataset, generate_dataset, save_dataset
from spectator.training.label_runs import (
    MIN_LABELS,
    SPLIT_RULE,
    LabelTrainingError,
    label_model_config,
    load_label_data,
    model_sizes,
    split_of,
)
from spectator.training.recipes import USER_TASK_RECIPE, label_batch_size, recipe_for

runner = CliRunner()
Counting = Callable[..., list[tuple[np.ndarray, np.ndarray]]]


def _train(url: str, out: Path, *extra: str, task: str = "counting", code: int = 0) -> str:
    result = runner.invoke(
        app,
        [
            "train", "--task", task, "--model", "csc", "--labels", url, "--out", str(out),
            "--max-epochs", "2", "--quiet", *extra,
        ],
    )  # fmt: skip
    assert result.exit_code == code, result.output
    return result.output


def _error(result_output: str) -> str:
    """The one line an error prints (and that it is one line, without a traceback)."""
    lines = [line for line in result_output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result_output
    assert "Traceback" not in result_output
    return lines[0]


def test_the_split_is_a_function_of_the_episode_id_and_never_moves(
    any_label_store: Any, counting: Counting, rng: np.random.Generator
) -> None:
    label_store = any_label_store
    ids = [f"run-{i}" for i in range(4000)]
    shares = {name: sum(split_of(i) == name for i in ids) / len(ids) for name in ("train", "val")}
    assert abs(shares["train"] - 0.8) < 0.03 and abs(shares["val"] - 0.1) < 0.02
    label_store.add_task("counting", 3)
    label_store.add_episodes("counting", counting(60, rng))
    before = load_label_data(label_store.url, "counting")
    label_store.add_episodes("counting", counting(200, rng), start=60)
    label_store.add_model_labels("counting-emb", counting(40, rng), prefix="m")
    after = load_label_data(label_store.url, "counting")
    assert len(after.labels) == 300
    for name, part in before.splits.items():
        kept = {label.episode_id for label in after.splits[name]}
        assert {label.episode_id for label in part} <= kept, name  # nobody moved
    for name, part in after.splits.items():
        assert all(split_of(label.episode_id) == name for label in part)
    assert after.record()["split"] == SPLIT_RULE and after.fingerprint != before.fingerprint


def test_the_model_is_sized_from_the_feature_count() -> None:
    assert model_sizes(3) == ((64, 32, 32), (32, 16))
    assert model_sizes(16) == ((64, 32, 32), (32, 16))
    assert model_sizes(40) == ((128, 64, 64), (64, 32))
    assert model_sizes(4096) == ((256, 128, 64), (64, 32))
    assert [label_batch_size(n) for n in (10, 240, 800, 2400, 24_000)] == [8, 8, 16, 64, 128]
    assert recipe_for("my_task", "emb", labels=800).batch_size == 16
    assert recipe_for("my_task") == USER_TASK_RECIPE
    assert recipe_for("my_task", labels=10, lr=None) == replace(USER_TASK_RECIPE, batch_size=8)
    assert recipe_for("key", labels=10) == recipe_for("key")  # built-in: its own recipe


@pytest.mark.slow
def test_a_user_task_trains_publishes_and_trains_again_when_labels_grow(
    label_store: Any, counting: Counting, rng: np.random.Generator, tmp_path: Path
) -> None:
    label_store.add_task("counting", 3, ["flag", "a", "b"])
    label_store.add_episodes("counting", counting(60, rng))
    out, models = tmp_path / "runs", tmp_path / "models"
    output = _train(label_store.url, out, "--publish", str(models))
    assert "user task, D=3" in output and "by sha256(episode_id) 80/10/10" in output
    assert "64-32-32 → 32-16" in output and "published counting-csc v1" in output
    run = out / "counting" / "csc" / "r00"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["split_seed"] is None and metrics["data"]["labels"] == 60
    assert metrics["data"]["split"] == SPLIT_RULE and metrics["test_reward_mse"] is None

    shipped = load_checkpoint(models / "counting-csc" / "v1.safetensors")
    assert shipped.name == "counting-csc" and shipped.version == 1
    config = shipped.model.config
    assert config.obs_names == ("flag", "a", "b") and config.encoder == (64, 32, 32)
    assert config.label_scale == 1.0 and config.normaliser.kind == "zscore"
    data = load_label_data(label_store.url, "counting")
    scale = data.train.valid_steps().std(0)
    np.testing.assert_allclose(config.normaliser.scale, scale, rtol=1e-4)

    again = _train(label_store.url, out, "--publish", str(models))
    assert "done already" in again and "nothing new to publish" in again
    label_store.add_episodes("counting", counting(20, rng), start=60)
    grown = _train(label_store.url, out, "--publish", str(models))
    assert "trained on 60 labels before, 80 now: training again" in grown
    assert "published counting-csc v2" in grown
    assert [p.name for p in (models / "counting-csc").glob("v*.safetensors")] == ["v2.safetensors"]


def test_labels_without_a_task_row_and_model_form_labels_of_a_builtin_task(
    label_store: Any, counting: Counting, rng: np.random.Generator
) -> None:
    label_store.add_episodes("wide", counting(30, rng, obs_dim=40))  # no TASKS row: D from labels
    data = load_label_data(label_store.url, "wide")
    assert data.task.origin == "labels" and data.task.obs_names[:2] == ("x0", "x1")
    config = label_model_config(data.task, "csc", data.train)
    assert config.obs_dim == 40 and config.encoder == (128, 64, 64) and config.head == (64, 32)
    assert label_model_config(data.task, "emb", data.train, "toy").encoder == (2,)

    label_store.add_model_labels("key-csc", counting(20, rng, obs_dim=2), prefix="k")
    label_store.add_episodes("key", counting(10, rng, obs_dim=2), prefix="kt")
    key = load_label_data(label_store.url, "key")
    assert key.task.builtin and len(key.labels) == 30
    config = label_model_config(key.task, "csc", key.train)
    assert config.preset == "nav2d" and config.obs_names == ("x", "y")


def test_too_few_labels_or_an_empty_split_say_how_many_are_needed(
    label_store: Any, counting: Counting, rng: np.random.Generator, tmp_path: Path
) -> None:
    label_store.add_task("counting", 3)
    label_store.add_episodes("counting", counting(5, rng))
    line = _error(_train(label_store.url, tmp_path / "runs", code=2))
    assert "5 labels of task 'counting'" in line and f"at least {MIN_LABELS}" in line

    label_store.add_task("lopsided", 3)
    train_only = [i for i in range(200) if split_of(f"lop-{i}") == "train"][:12]
    for i in train_only:
        label_store.add_episodes("lopsided", counting(1, rng), prefix="lop", start=i)
    line = _error(_train(label_store.url, tmp_path / "runs", task="lopsided", code=2))
    assert "12 train / 0 validation / 0 test" in line and "needs at least one" in line
    assert not (tmp_path / "runs").exists()


def test_a_missing_or_empty_store_and_labels_of_another_size_are_one_line(
    label_store: Any, counting: Counting, rng: np.random.Generator, tmp_path: Path
) -> None:
    missing = f"sqlite:///{tmp_path / 'nowhere.sqlite'}"
    assert "no label database at" in _error(_train(missing, tmp_path / "r", code=2))
    assert not (tmp_path / "nowhere.sqlite").exists()
    line = _error(_train(label_store.url, tmp_path / "r", task="key", code=2))
    assert "no return labels of task 'key'" in line
    assert "unknown task 'nothing'" in _error(
        _train(label_store.url, tmp_path / "r", task="nothing", code=2)
    )
    label_store.add_task("counting", 3)
    label_store.add_episodes("counting", counting(12, rng, obs_dim=4))
    line = _error(_train(label_store.url, tmp_path / "r", code=2))
    assert "12 of the 12 labels of task 'counting' observe 4 features; the task observes 3" in line
    with pytest.raises(LabelTrainingError, match="observe 4 features"):
        load_label_data(label_store.url, "counting")


def test_a_dataset_of_another_task_or_size_is_refused(tmp_path: Path) -> None:
    toggle = save_dataset(generate_dataset("toggle_switch", 20, seed=0), tmp_path / "mine.npz")
    command = ["train", "--task", "key", "--model", "csc", "--out", str(tmp_path / "runs")]
    result = runner.invoke(app, [*command, "--data", str(toggle), "--quiet"])
    assert result.exit_code == 2
    assert "holds task 'toggle_switch', not 'key'" in _error(result.output)

    n, t = 6, 5
    wide = Dataset(
        task="key", observations=np.zeros((n, t, 4), np.float32),
        rewards=np.zeros((n, t), np.float32), hidden=np.zeros((n, t, 0), np.float32),
        returns=np.zeros(n), lengths=np.full(n, t), outcomes=np.zeros(n, np.int64),
    )  # fmt: skip
    path = save_dataset(wide, tmp_path / "wide.npz")
    result = runner.invoke(app, [*command, "--data", str(path), "--quiet"])
    assert result.exit_code == 2
    assert "observes 4 features; task 'key' observes 2 (x, y)" in _error(result.output)
    assert not (tmp_path / "runs").exists()

    user = runner.invoke(app, ["train", "--task", "mine", "--model", "csc", "--quiet"])
    assert user.exit_code == 2 and "pass --labels URL" in _error(user.output)
    both = runner.invoke(app, [*command, "--data", str(path), "--labels", "sqlite:///x"])
    assert both.exit_code == 2 and "not both" in _error(both.output)


def test_publishing_then_reloads_the_server_with_the_token(
    label_store: Any,
    counting: Counting,
    rng: np.random.Generator,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import httpx

    calls: list[tuple[str, dict[str, str]]] = []

    def post(url: str, headers: dict[str, str], timeout: float) -> httpx.Response:
        calls.append((url, headers))
        return httpx.Response(200, json={"added": ["counting-csc@1"]})

    monkeypatch.setattr(httpx, "post", post)
    label_store.add_task("counting", 3)
    label_store.add_episodes("counting", counting(40, rng))
    models = tmp_path / "models"
    monkeypatch.setenv("SPECTATOR_TOKEN", "secret")
    output = _train(
        label_store.url, tmp_path / "runs", "--publish", str(models),
        "--server", "http://127.0.0.1:9/", "--repeats", "2",
    )  # fmt: skip
    assert "published counting-csc v1" in output and "of 2" in output
    assert "reloaded: added counting-csc@1" in output
    assert calls == [("http://127.0.0.1:9/v1/admin/reload", {"Authorization": "Bearer secret"})]
    assert load_checkpoint(models / "counting-csc" / "v1.safetensors").name == "counting-csc"
    alone = runner.invoke(app, ["train", "--task", "key", "--model", "csc", "--server", "x"])
    assert alone.exit_code == 2 and "--publish" in alone.output
