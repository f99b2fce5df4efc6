"""Training smoke tests on tiny data: the loss falls, early stopping keeps the best epoch,
and the saved checkpoint streams exactly the rewards that were evaluated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from spectator.models import ModelConfig, build_model, fit_zscore, load_checkpoint, save_checkpoint
from spectator.training.bags import Bags, length_bucketed_batches
from spectator.training.metrics import evaluate_bags, predict_bags
from spectator.training.mil_training import TrainConfig, train_model


def _push_switch_bags(rng: np.random.Generator, n: int) -> Bags:
    """Push-switch-like bags: a push flips a hidden switch that pays v while on."""
    T = 12
    lengths = rng.integers(6, T + 1, n)
    push = (rng.random((n, T)) < 0.3).astype(np.float32)
    value = rng.random((n, T)).astype(np.float32)
    switch = np.cumsum(push, axis=1) % 2
    mask = np.arange(T)[None] < lengths[:, None]
    rewards = (switch * value * mask).astype(np.float32)
    obs = np.stack([push, value], -1) * mask[..., None]
    return Bags(obs.astype(np.float32), lengths, rewards.sum(1).astype(np.float32), rewards)


def test_length_buckets_cover_every_bag_once(rng: np.random.Generator) -> None:
    lengths = rng.integers(1, 500, 1000)
    batches = list(length_bucketed_batches(lengths, 32, rng, chunk=4))
    seen = np.concatenate(batches)
    assert sorted(seen.tolist()) == list(range(1000))
    spread = np.mean([np.ptp(lengths[b]) for b in batches])
    assert spread < 0.5 * np.ptp(lengths)  # batches group similar lengths


@pytest.mark.slow
def test_training_reduces_the_loss_and_restores_the_best_epoch(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    train, val = _push_switch_bags(rng, 256), _push_switch_bags(rng, 64)
    config = ModelConfig.from_preset("csc", "toy", normaliser=fit_zscore(train.valid_steps()))
    model = build_model(config)
    before = evaluate_bags(model, val)
    result = train_model(
        model, train, val, TrainConfig(lr=1e-2, batch_size=16, max_epochs=12, patience=12)
    )
    after = evaluate_bags(model, val)
    assert result.history[-1].train_loss < 0.5 * result.history[0].train_loss
    assert after.return_mse < 0.5 * before.return_mse
    assert after.return_mse == result.best_val_return_mse
    assert result.best_val_return_mse == min(h.val_return_mse for h in result.history)

    path = tmp_path / "m.safetensors"
    save_checkpoint(model, path, task="push_switch", metrics={"val_return_mse": after.return_mse})
    loaded = load_checkpoint(path).model
    _, evaluated = predict_bags(loaded, val)
    with torch.inference_mode():
        state = loaded.initial_state(len(val))
        x = torch.from_numpy(val.observations)
        streamed = []
        for t in range(x.shape[1]):
            r, state = loaded.step(x[:, t], state)
            streamed.append(r)
    mask = np.arange(x.shape[1])[None] < val.lengths[:, None]
    np.testing.assert_allclose(torch.stack(streamed, 1).numpy()[mask], evaluated[mask], atol=1e-5)


def test_training_is_reproducible(rng: np.random.Generator) -> None:
    train, val = _push_switch_bags(rng, 64), _push_switch_bags(rng, 16)
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = build_model(ModelConfig.from_preset("ins", "toy"))
        train_model(model, train, val, TrainConfig(max_epochs=3, batch_size=8, seed=5))
        outs.append(predict_bags(model, val)[0])
    np.testing.assert_array_equal(outs[0], outs[1])


def test_patience_stops_early(rng: np.random.Generator) -> None:
    train, val = _push_switch_bags(rng, 32), _push_switch_bags(rng, 16)
    model = build_model(ModelConfig.from_preset("isnn", "toy"))
    result = train_model(model, train, val, TrainConfig(lr=0.0, max_epochs=50, patience=3))
    assert result.epochs_run == 4  # epoch 0 is best with lr 0; three more without progress


def test_metrics_are_label_scaled(rng: np.random.Generator) -> None:
    bags = _push_switch_bags(rng, 8)
    scaled = Bags(bags.observations, bags.lengths, bags.returns * 100, bags.rewards * 100)
    model = build_model(ModelConfig.from_preset("ins", "toy"))
    big = build_model(ModelConfig.from_preset("ins", "toy", label_scale=100.0))
    big.load_state_dict(model.state_dict())
    a, b = evaluate_bags(model, bags), evaluate_bags(big, scaled)
    assert np.isclose(a.return_mse, b.return_mse, rtol=1e-4)
    assert a.reward_mse is not None and b.reward_mse is not None
    assert np.isclose(a.reward_mse, b.reward_mse, rtol=1e-4)
