"""The Huber return loss (``TrainConfig.return_huber``): its shape, its threshold, the same
members trained together as alone, and what it is for: a few wrong return labels pull a
model trained on it less far than one trained on the squared error."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from spectator.models import ModelConfig, build_model, fit_zscore
from spectator.training.bags import Bags
from spectator.training.member_training import member_configs, train_members
from spectator.training.metrics import evaluate_bags
from spectator.training.mil_training import (
    TrainConfig,
    huber_delta,
    return_error_loss,
    train_model,
)
from tests.training.conftest import flag_bags


def _bags(n: int, seed: int) -> Bags:
    return flag_bags(n, seed, t_max=10)


def _model(train: Bags, seed: int):  # type: ignore[no-untyped-def]
    config = ModelConfig.from_preset("csc", "nav2d", normaliser=fit_zscore(train.valid_steps()))
    torch.manual_seed(seed)
    return build_model(config)


def test_the_loss_is_the_squared_error_inside_and_grows_linearly_beyond() -> None:
    err = torch.tensor([-3.0, -0.5, 0.0, 0.2, 0.5, 2.0], requires_grad=True)
    torch.testing.assert_close(return_error_loss(err, None), err**2)
    loss = return_error_loss(err, 0.5)
    expected = torch.tensor([2 * 0.5 * 3 - 0.25, 0.25, 0.0, 0.04, 0.25, 2 * 0.5 * 2 - 0.25])
    torch.testing.assert_close(loss.detach(), expected)
    loss.sum().backward()  # type: ignore[no-untyped-call]
    assert err.grad is not None
    assert float(err.grad.abs().max()) == pytest.approx(1.0)  # 2·delta: a bounded pull


def test_the_threshold_is_a_multiple_of_the_labelled_training_returns_std() -> None:
    train = _bags(40, 0)
    assert huber_delta(TrainConfig(), train, 1.0) is None
    delta = huber_delta(TrainConfig(return_huber=0.5), train, 2.0)
    assert delta == pytest.approx(0.5 * float(np.std(train.returns / 2.0)), rel=1e-6)
    have = np.arange(40) < 25
    partial = replace(train, returns=np.where(have, train.returns, np.nan), has_return=have)
    assert huber_delta(TrainConfig(return_huber=1.0), partial, 1.0) == pytest.approx(
        float(np.std(train.returns[:25])), rel=1e-6
    )
    with pytest.raises(ValueError, match="positive"):
        huber_delta(TrainConfig(return_huber=-1.0), train, 1.0)


def test_members_with_their_own_thresholds_train_together_as_alone() -> None:
    trains = [_bags(40 + 10 * k, 10 + k) for k in range(2)]  # other stds, other thresholds
    vals = [_bags(8, 20 + k) for k in range(2)]
    recipe = TrainConfig(lr=3e-3, batch_size=8, max_epochs=2, patience=5, return_huber=0.3)
    configs = member_configs(recipe, [1, 2])
    models = [_model(trains[k], k) for k in range(2)]
    alone = [copy.deepcopy(m) for m in models]
    alone_results = [
        train_model(m, t, v, c) for m, t, v, c in zip(alone, trains, vals, configs, strict=True)
    ]
    results = train_members(models, trains, vals, configs)
    for a, b in zip(models, alone, strict=True):
        for (name, p), q in zip(a.named_parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=2e-4, atol=1e-4, msg=name)
    for r, a in zip(results, alone_results, strict=True):
        # the criterion is the Huber loss, below the squared error it is recorded beside
        assert [h.val_loss for h in r.history] == pytest.approx(
            [h.val_loss for h in a.history], rel=1e-3
        )
        assert all(h.val_loss <= h.val_return_mse + 1e-9 for h in r.history)


def test_wrong_labels_pull_a_huber_trained_model_less_far() -> None:
    train, val, test = _bags(120, 0), _bags(20, 1), _bags(60, 2)
    wrong = np.random.default_rng(3).choice(120, 12, replace=False)
    returns = train.returns.copy()
    returns[wrong] += 40.0  # a tenth of the labels far off
    noisy = replace(train, returns=returns)
    recipe = TrainConfig(lr=3e-3, batch_size=16, max_epochs=25, patience=25)
    fits = {}
    for huber in (None, 0.5):
        model = _model(noisy, 0)
        train_model(model, noisy, val, replace(recipe, return_huber=huber))
        fits[huber] = evaluate_bags(model, test).reward_mse
    assert fits[0.5] < 0.5 * fits[None], fits
