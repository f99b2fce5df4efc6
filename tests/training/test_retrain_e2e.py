"""The retraining loop end to end on tiny data (toggle switch, a few hundred bags): labels
in through the API, `spectator retrain`, the gate accepting a better version (which the
running server then serves to new sessions while a running session stays on its version)
and refusing one fine-tuned on poisoned labels."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from spectator.cli import app as cli
from spectator.models import ModelConfig, build_model, fit_zscore, read_checkpoint, save_checkpoint
from spectator.service import Settings, create_app
from spectator.training.datasets import generate_dataset, save_dataset, split_indices
from spectator.training.mil_training import TrainConfig, train_model
from spectator.training.runs import dataset_bags

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient

pytestmark = pytest.mark.slow

MODEL = "toggle_switch-csc"


def _weak_first_version(base: Path, models: Path) -> None:
    """v1: three epochs on the base training split, so that more training can beat it."""
    bags, _ = dataset_bags(base)
    train, val, _ = split_indices(len(bags), seed=0)
    torch.manual_seed(0)
    config = ModelConfig.from_preset(
        "csc",
        "toy",
        obs_names=("switch", "value"),
        normaliser=fit_zscore(bags.subset(train).valid_steps()),
    )
    model = build_model(config)
    recipe = TrainConfig(lr=3e-3, batch_size=32, max_epochs=3, patience=3)
    train_model(model, bags.subset(train), bags.subset(val), recipe)
    path = models / MODEL / "v1.safetensors"
    save_checkpoint(model, path, task="toggle_switch", training={"split_seed": 0})


def _retrain(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["retrain", "--model", MODEL, "--quiet", *args])
    return result.exit_code, result.output


def test_the_gate_publishes_a_better_version_and_refuses_a_worse_one(tmp_path: Path) -> None:
    base, models = tmp_path / "base.npz", tmp_path / "models"
    save_dataset(generate_dataset("toggle_switch", 300, seed=0), base)
    _weak_first_version(base, models)
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    common = ["--labels", url, "--base-dataset", str(base), "--models", str(models)]
    fresh = generate_dataset("toggle_switch", 120, seed=1)
    noise = np.random.default_rng(2).normal(0, 0.1, len(fresh))
    settings = Settings(models_dir=models, poll_interval_s=0, label_store=url)
    with TestClient(create_app(settings)) as client:
        deadline = time.monotonic() + 10
        while client.get("/readyz").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        running = client.post("/v1/sessions", json={"model": MODEL}).json()["session_id"]
        first = {"t": 0, "observations": fresh.bag(0)[0][:2].tolist()}
        assert client.post(f"/v1/sessions/{running}/steps", json=first).is_success

        for i in range(len(fresh)):
            body = {
                "model": MODEL,
                "observations": fresh.bag(i)[0].tolist(),
                "return": float(fresh.returns[i] + noise[i]),
                "episode_id": f"good-{i}",
                "source": "oracle",
            }
            assert client.post("/v1/labels", json=body).status_code == 201

        # Accepted: more training on base + good labels beats the weak v1 on base test.
        report = tmp_path / "accepted.json"
        code, output = _retrain(
            *common,
            "--max-epochs",
            "15",
            "--patience",
            "15",
            "--lr",
            "3e-3",
            "--report",
            str(report),
        )
        assert code == 0, output
        assert "PASSED" in output and f"published {MODEL} v2" in output
        meta = read_checkpoint(models / MODEL / "v2.safetensors").metadata
        gate = meta["gate"]
        assert gate["passed"] and gate["current_version"] == 1
        assert (
            gate["candidate"]
            < gate["current"]
            == pytest.approx(
                json.loads(report.read_text())["metrics"]["current"]["base_test_return_mse"]
            )
        )
        assert meta["version"] == 2 and meta["retrain"]["labels"] == len(fresh)
        assert meta["metrics"]["base_test_return_mse"] == gate["candidate"]

        # The server serves v2 to new sessions; the running one finishes on v1.
        assert client.post("/v1/admin/reload").json()["added"] == [f"{MODEL}@2"]
        later = {"t": 2, "observations": fresh.bag(0)[0][2:4].tolist()}
        assert client.post(f"/v1/sessions/{running}/steps", json=later).is_success
        assert client.get(f"/v1/sessions/{running}").json()["version"] == 1
        assert client.post("/v1/sessions", json={"model": MODEL}).json()["version"] == 2

        # Refused: labels that contradict the task pull the model away from the base data.
        for i in range(len(fresh)):
            body = {
                "model": MODEL,
                "observations": fresh.bag(i)[0].tolist(),
                "return": float(-20.0 - 3.0 * fresh.returns[i]),
                "episode_id": f"poison-{i}",
                "source": "poison",
            }
            assert client.post("/v1/labels", json=body).status_code == 201
        report = tmp_path / "refused.json"
        code, output = _retrain(
            *common,
            *("--source", "poison", "--label-repeat", "3", "--max-epochs", "8"),
            *("--lr", "3e-3", "--report", str(report)),
        )
        assert code == 3, output
        assert "REFUSED" in output and f"not published: {MODEL} stays at v2" in output
        refused = json.loads(report.read_text())
        assert not refused["published"] and refused["gate"]["current_version"] == 2
        assert refused["gate"]["candidate"] > refused["gate"]["current"]
        assert not (models / MODEL / "v3.safetensors").exists()
        assert sorted(p.name for p in (models / MODEL).iterdir()) == [
            "v1.safetensors",
            "v2.safetensors",
        ]
        assert client.post("/v1/admin/reload").json()["added"] == []
