"""Preferences alone, end to end over a real server (issue 21): create a task over HTTP, store
unlabelled episodes, send only pairwise preferences (no return labels exist), ``spectator
train --labels ... --publish --server``, and the served returns rank held-out episodes (new
ones, never stored) far better than chance.

The toy task: each step shows a feature ``x`` and a noise feature; the hidden reward pays 1 on
every step where ``x > 0.5``, so an episode's true return is that count. Each episode has its
own share of such steps, so the returns spread over 0..STEPS. The labeller is noiseless: a is
preferred when its true return is higher, a tie when they are equal.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from e2e_helpers import StartServer

from spectator.client import RewardClient
from spectator.client.api_calls import is_problem
from spectator.training.metrics import rank_correlation

STEPS = 12
EPISODES = 150
PAIRS = 400
HELD_OUT = 40
THRESHOLD = 0.7  # Spearman's ρ of served against true returns; chance is 0 ± 1/√39 ≈ 0.16


def _episodes(n: int, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """``n`` episodes (T, 2) and their true returns (how many steps have x > 0.5)."""
    rng = np.random.default_rng(seed)
    observations, returns = [], []
    for _ in range(n):
        high = rng.random(STEPS) < rng.random()  # this episode's share of rewarded steps
        u = rng.random(STEPS)
        x = np.where(high, 0.5 + 0.5 * u, 0.5 * u)
        noise = rng.random(STEPS)
        observations.append(np.stack([x, noise], axis=1).astype(np.float32))
        returns.append(float(np.sum(x > 0.5)))
    return observations, np.asarray(returns)


def _noiseless_pairs(returns: np.ndarray, n: int, seed: int) -> list[tuple[str, str, str]]:
    """``n`` pairs of distinct stored episodes, judged from their true returns."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, len(returns), n)
    b = (a + rng.integers(1, len(returns), n)) % len(returns)  # never a itself
    judged = np.where(returns[a] > returns[b], "a", np.where(returns[a] < returns[b], "b", "tie"))
    return [(f"ep-{i}", f"ep-{j}", str(p)) for i, j, p in zip(a, b, judged, strict=True)]


def test_preferences_alone_train_a_served_model_that_ranks_held_out_episodes(
    start_server: StartServer, tmp_path: Path
) -> None:
    models, runs = tmp_path / "models", tmp_path / "runs"
    models.mkdir()
    store = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    server = start_server(models_dir=str(models), label_store=store)
    client = RewardClient(server.url, timeout=30)
    client.create_task("above_half", 2, obs_names=["x", "noise"])

    observations, returns = _episodes(EPISODES, seed=0)
    stored = client.add_episodes(
        "above_half",
        [{"observations": x, "episode_id": f"ep-{i}"} for i, x in enumerate(observations)],
        source="test",
    )
    assert not any(is_problem(item) for item in stored)
    pairs = _noiseless_pairs(returns, PAIRS, seed=1)
    sent = client.prefer_many("above_half", pairs, source="oracle")
    assert sent["errors"] == 0, [i for i in sent["items"] if is_problem(i)][:3]
    task = client.task("above_half")
    assert task["labels"] == {"return": 0, "preference": PAIRS, "rating": 0}
    assert task["episodes"] == EPISODES

    env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
    command = [
        sys.executable, "-m", "spectator.cli", "train", "--task", "above_half", "--model", "csc",
        "--labels", store, "--out", str(runs), "--publish", str(models), "--server", server.url,
        "--max-epochs", "30", "--seed", "0", "--quiet",
    ]  # fmt: skip
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "above_half-csc" in [m.name for m in client.models()]  # reloaded: served now

    held_out, true_returns = _episodes(HELD_OUT, seed=2)  # never stored, never compared
    served = client.rewards("above_half-csc", held_out).returns
    client.close()
    rho = rank_correlation(served, true_returns)
    assert rho is not None
    # Chance, measured: the same statistic for the served returns in a random order.
    rng = np.random.default_rng(3)
    null = [rank_correlation(rng.permutation(served), true_returns) or 0.0 for _ in range(1000)]
    print(f"served Spearman {rho:.3f}; shuffled: max {max(null):.3f}")
    assert rho > THRESHOLD, (rho, result.stdout)
    assert rho > max(null) + 0.2, (rho, max(null))
