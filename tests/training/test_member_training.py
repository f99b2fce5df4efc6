"""Members trained together (training/member_training.py) against the same members trained
one by one with ``train_model``: same seeds, same weights to float tolerance."""

from __future__ import annotations

import copy
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from spectator.models import MILRewardModel, ModelConfig, build_model, fit_zscore
from spectator.training.bags import Bags
from spectator.training.member_training import member_configs, train_members
from spectator.training.mil_training import TrainConfig, train_model
from tests.training.conftest import flag_bags as _bags


def _members(arch: str, preset: str, seeds: list[int], train: Bags) -> list[MILRewardModel]:
    config = ModelConfig.from_preset(arch, preset, normaliser=fit_zscore(train.valid_steps()))
    models = []
    for s in seeds:
        torch.manual_seed(1000 + s)
        models.append(build_model(config))
    return models


def _alone(models, trains, vals, configs):  # type: ignore[no-untyped-def]
    out = []
    for model, train, val, config in zip(models, trains, vals, configs, strict=True):
        alone = copy.deepcopy(model)
        out.append((alone, train_model(alone, train, val, config)))
    return out


def _assert_same(
    together: list[MILRewardModel], alone: list[MILRewardModel], atol: float = 2e-5
) -> None:
    for a, b in zip(together, alone, strict=True):
        for (name, p), q in zip(a.named_parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=2e-4, atol=atol, msg=name)


@pytest.mark.parametrize(
    ("arch", "preset"), [("csc", "nav2d"), ("ins", "nav2d"), ("emb", "toy"), ("isnn", "nav2d")]
)
def test_one_epoch_together_equals_each_member_alone(arch: str, preset: str) -> None:
    train, val = _bags(70, 0), _bags(20, 1)
    recipe = TrainConfig(lr=3e-3, batch_size=16, max_epochs=1, patience=5)
    configs = member_configs(recipe, [0, 1, 2])
    models = _members(arch, preset, [0, 1, 2], train)
    alone = _alone(models, [train] * 3, [val] * 3, configs)
    results = train_members(models, [train] * 3, [val] * 3, configs)
    _assert_same(models, [m for m, _ in alone])
    for r, (_, a) in zip(results, alone, strict=True):
        assert r.history[0].train_loss == pytest.approx(a.history[0].train_loss, rel=1e-4)
        assert r.best_val_return_mse == pytest.approx(a.best_val_return_mse, rel=1e-3)


def test_own_splits_early_stopping_and_clipping_match_too() -> None:
    """Members on splits of different sizes (so some run out of batches before others),
    weight decay, a cosine schedule, tight clipping, and patience that stops members at
    different epochs: still each member as if alone, up to float rounding grown over the
    epochs. How much rounding grows is the training's own sensitivity: one member alone,
    trained twice from weights 1e-7 apart, ended 2e-3 apart after six epochs here, so the
    weights are held to 1e-3 and the validation figures to 1e-3 relative."""
    trains = [_bags(50 + 9 * k, 10 + k) for k in range(3)]
    vals = [_bags(6, 20 + k) for k in range(3)]
    recipe = TrainConfig(
        lr=3e-3, batch_size=8, max_epochs=6, patience=1, weight_decay=1e-4, min_lr_ratio=0.1,
        grad_clip=0.05,
    )  # fmt: skip
    configs = member_configs(recipe, [3, 4, 5])
    models = [_members("csc", "nav2d", [k], trains[k])[0] for k in range(3)]
    alone = _alone(models, trains, vals, configs)
    results = train_members(models, trains, vals, configs)
    _assert_same(models, [m for m, _ in alone], atol=1e-3)
    for r, (_, a) in zip(results, alone, strict=True):
        together_val = [h.val_return_mse for h in r.history]
        assert together_val == pytest.approx([h.val_return_mse for h in a.history], rel=1e-3)
    assert [r.epochs_run for r in results] == [a.epochs_run for _, a in alone] == [3, 2, 6]
    assert [r.best_epoch for r in results] == [a.best_epoch for _, a in alone]


def test_forget_bias_starts_every_member_there_together_as_alone() -> None:
    """``forget_bias``: each member's LSTM starts training from that forget-gate bias (at lr 0
    it is still there after an epoch; the other gates' biases untouched), and members trained
    together with it still equal the same members trained alone."""
    train, val = _bags(40, 0), _bags(10, 1)
    still = TrainConfig(lr=0.0, batch_size=16, max_epochs=1, patience=5, forget_bias=2.5)
    models = _members("csc", "nav2d", [0, 1], train)
    before = [m.lstm.bias_ih_l0.detach().clone() for m in models]
    train_members(models, [train] * 2, [val] * 2, member_configs(still, [0, 1]))
    for model, b in zip(models, before, strict=True):
        h = model.hidden_size
        b_ih, b_hh = model.lstm.bias_ih_l0.detach(), model.lstm.bias_hh_l0.detach()
        assert torch.equal(b_ih[h : 2 * h], torch.full((h,), 2.5))
        assert torch.equal(b_hh[h : 2 * h], torch.zeros(h))
        assert torch.equal(torch.cat([b_ih[:h], b_ih[2 * h :]]), torch.cat([b[:h], b[2 * h :]]))
    configs = member_configs(replace(still, lr=3e-3), [0, 1])
    models = _members("csc", "nav2d", [0, 1], train)
    alone = _alone(models, [train] * 2, [val] * 2, configs)
    assert all(m.lstm.bias_ih_l0[2].item() != 2.5 for m in models)  # set by training only
    train_members(models, [train] * 2, [val] * 2, configs)
    _assert_same(models, [m for m, _ in alone])


def test_members_must_share_their_recipe_but_the_seed() -> None:
    train = _bags(20, 0)
    models = _members("csc", "toy", [0, 1], train)
    recipe = TrainConfig(max_epochs=1)
    with pytest.raises(ValueError, match="must share lr"):
        train_members(models, [train] * 2, [train] * 2, [recipe, replace(recipe, lr=0.1)])
    with pytest.raises(ValueError, match="one TrainConfig per member"):
        train_members(models, [train] * 2, [train] * 2, [recipe])


def test_members_lstms_one_by_one_give_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """Above BLOCK_DIAGONAL_MAX hidden units in all, each member's LSTM runs on its own."""
    from spectator.training import member_training

    monkeypatch.setattr(member_training, "BLOCK_DIAGONAL_MAX", 0)
    train, val = _bags(40, 0), _bags(10, 1)
    configs = member_configs(TrainConfig(lr=3e-3, batch_size=16, max_epochs=1), [0, 1])
    models = _members("csc", "nav2d", [0, 1], train)
    alone = _alone(models, [train] * 2, [val] * 2, configs)
    train_members(models, [train] * 2, [val] * 2, configs)
    _assert_same(models, [m for m, _ in alone])


def test_runs_trained_together_keep_the_records_of_runs_trained_alone(tmp_path: Path) -> None:
    from spectator.training.datasets import generate_dataset, save_dataset
    from spectator.training.recipes import recipe_for
    from spectator.training.runs import RunSpec, train_run, train_runs

    data = tmp_path / "push_switch.npz"
    save_dataset(generate_dataset("push_switch", 120, seed=1), data)
    recipe = replace(recipe_for("push_switch", "csc"), max_epochs=3, restarts=2)

    def specs(out: Path) -> list[RunSpec]:
        return [RunSpec("push_switch", "csc", k, data, out, recipe) for k in (0, 1)]

    together = train_runs(specs(tmp_path / "together"))
    alone = [train_run(spec) for spec in specs(tmp_path / "alone")]
    for t, a in zip(together, alone, strict=True):
        assert t["trained_with"] == 4 and "trained_with" not in a  # 2 repeats × 2 starts
        assert [s["seed"] for s in t["starts"]] == [s["seed"] for s in a["starts"]]
        assert t["seed"] == a["seed"] and t["best_epoch"] == a["best_epoch"]
        for key in ("val_return_mse", "test_return_mse", "test_reward_mse"):
            assert t[key] == pytest.approx(a[key], rel=1e-3)
    folder = tmp_path / "together" / "push_switch" / "csc" / "r01"
    assert json.loads((folder / "metrics.json").read_text())["repeat"] == 1
    assert (folder / "model.safetensors").exists() and (folder / "history.json").exists()
    assert train_runs(specs(tmp_path / "together")) == together  # finished: read back
