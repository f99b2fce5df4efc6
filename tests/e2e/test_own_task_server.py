"""Your own task, end to end over a real server: create a task over HTTP, post labelled
episodes of a toy environment in batches, ``spectator train --labels ... --publish --server``,
and the served model's per-step rewards beat the best memoryless predictor on held-out
episodes.

The toy task: each step shows a button (pressed with probability 0.2) and a noise feature;
the hidden reward pays 1 on every step once the button has been pressed at least twice in
the episode. No function of the current observation can know that count.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import StartServer

from spectator.client import RewardClient

pytestmark = pytest.mark.slow

STEPS = 20


def _episodes(n: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    observations, rewards = [], []
    for _ in range(n):
        button = (rng.random(STEPS) < 0.2).astype(np.float32)
        noise = rng.random(STEPS).astype(np.float32)
        observations.append(np.stack([button, noise], axis=1))  # T,D
        rewards.append((np.cumsum(button) >= 2).astype(np.float32))  # T
    return observations, rewards


def _best_memoryless_mse(observations: list[np.ndarray], rewards: list[np.ndarray]) -> float:
    """The per-step MSE of E[r | current observation], fitted on the very episodes it is
    scored on (flattering it): the reward depends on the observation only through the
    button, so the conditional mean per button value is the best memoryless predictor."""
    x = np.concatenate(observations)[:, 0]
    r = np.concatenate(rewards)
    predicted = np.where(x > 0.5, r[x > 0.5].mean(), r[x <= 0.5].mean())
    return float(np.mean((predicted - r) ** 2))


def test_a_task_created_over_http_trains_from_its_labels_and_is_served(
    start_server: StartServer, tmp_path: Path
) -> None:
    models, runs = tmp_path / "models", tmp_path / "runs"
    models.mkdir()
    store = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    server = start_server(models_dir=str(models), label_store=store)
    client = RewardClient(server.url, timeout=30)
    task = client.create_task("counter", 2, obs_names=["button", "noise"])
    assert task["name"] == "counter" and task["builtin"] is False

    observations, rewards = _episodes(300, seed=0)
    items = [
        {"task": "counter", "observations": x.tolist(), "return": float(r.sum()),
         "episode_id": f"train-{i}", "source": "test"}
        for i, (x, r) in enumerate(zip(observations, rewards, strict=True))
    ]  # fmt: skip
    for start in range(0, len(items), 100):
        assert client.label_batch(items[start : start + 100])["errors"] == 0
    assert client.label_batch(items[:100])["errors"] == 0  # a retried batch is stored once
    assert client.task("counter")["labels"]["return"] == 300

    env = {**os.environ, "SPECTATOR_URL": server.url}
    command = [
        sys.executable, "-m", "spectator.cli", "train", "--task", "counter", "--model", "csc",
        "--labels", store, "--out", str(runs), "--publish", str(models), "--server", server.url,
        "--max-epochs", "40",
    ]  # fmt: skip
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "counter-csc" in [m.name for m in client.models()]

    held_out, true_rewards = _episodes(100, seed=1)
    scored = client.rewards("counter-csc", held_out)
    served_mse = float(
        np.mean(
            np.concatenate([p - r for p, r in zip(scored.rewards, true_rewards, strict=True)]) ** 2
        )
    )
    memoryless = _best_memoryless_mse(held_out, true_rewards)
    print(f"served {served_mse:.4f} memoryless {memoryless:.4f}")
    assert served_mse < memoryless, (served_mse, memoryless)
    client.close()
