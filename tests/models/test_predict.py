"""numpy helpers: predict, predict_step, NumpyStepper, normalisers and the label scale."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spectator.models import MILRewardModel, NumpyStepper, build_model, fit_minmax, fit_zscore
from spectator.models.config import ModelConfig


def test_predict_matches_forward_for_ragged_trajectories(
    model: MILRewardModel, rng: np.random.Generator
) -> None:
    D = model.config.obs_dim
    trajectories = [rng.normal(size=(n, D)).astype(np.float32) for n in (5, 17, 1)]
    model.train()  # predict must switch to eval itself and restore the mode
    predictions = model.predict(trajectories)
    assert model.training
    model.eval()
    for traj, pred in zip(trajectories, predictions, strict=True):
        with torch.inference_mode():
            out = model(torch.from_numpy(traj)[None], torch.tensor([len(traj)]))
        assert pred.rewards.shape == (len(traj),)
        assert pred.hidden.shape == (len(traj), model.hidden_size)
        np.testing.assert_allclose(pred.rewards, out.rewards[0].numpy(), atol=1e-5 * 100)
        np.testing.assert_allclose(pred.returns, out.returns[0].numpy(), atol=1e-4 * 100)


def test_predict_step_streams(model: MILRewardModel, rng: np.random.Generator) -> None:
    D = model.config.obs_dim
    traj = rng.normal(size=(9, D)).astype(np.float32)
    [whole] = model.predict([traj])
    state = None
    for t in range(9):
        r, h, state = model.predict_step(traj[t : t + 1], state)
        assert r.shape == (1,)
        np.testing.assert_allclose(r[0], whole.rewards[t], atol=1e-5 * 100)
        np.testing.assert_allclose(h[0], whole.hidden[t], atol=1e-5)


def test_numpy_stepper_equals_torch_step(model: MILRewardModel, rng: np.random.Generator) -> None:
    D = model.config.obs_dim
    stepper = NumpyStepper.from_model(model)
    x = rng.normal(size=(3, 40, D)).astype(np.float32)
    h, c, prev = stepper.initial_state(3)
    with torch.inference_mode():
        state = model.initial_state(3)
        for t in range(40):
            r_np, h, c, prev = stepper.step(x[:, t], h, c, prev)
            r_t, state = model.step(torch.from_numpy(x[:, t]), state)
            np.testing.assert_allclose(r_np, r_t.numpy(), atol=1e-5 * model.config.label_scale)
            np.testing.assert_allclose(h, state.h.numpy(), atol=1e-5)
            np.testing.assert_allclose(c, state.c.numpy(), atol=1e-5)


def test_fit_zscore_and_minmax(rng: np.random.Generator) -> None:
    x = rng.normal(loc=[3.0, -2.0], scale=[2.0, 0.5], size=(500, 2))
    z = fit_zscore(x)
    np.testing.assert_allclose(z.shift, x.mean(0))
    np.testing.assert_allclose(z.scale, x.std(0))
    m = fit_minmax([x[:200], x[200:]])
    normalised = (x - np.array(m.shift)) / np.array(m.scale)
    np.testing.assert_allclose(normalised.min(0), [-0.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(normalised.max(0), [0.5, 0.5], atol=1e-12)
    constant = fit_zscore(np.ones((10, 1)))
    assert constant.scale == (1.0,)
    with pytest.raises(ValueError, match="NaN"):
        fit_zscore(np.array([[np.nan, 1.0]]))


def test_normaliser_and_label_scale_are_applied(rng: np.random.Generator) -> None:
    x = rng.normal(loc=10.0, scale=3.0, size=(1, 8, 2)).astype(np.float32)
    spec = fit_zscore(x)
    base = build_model(ModelConfig.from_preset("ins", "nav2d")).eval()
    scaled = build_model(
        ModelConfig.from_preset("ins", "nav2d", normaliser=spec, label_scale=100.0)
    ).eval()
    scaled.load_state_dict(base.state_dict())
    normalised = (x - np.array(spec.shift, np.float32)) / np.array(spec.scale, np.float32)
    [a] = base.predict(normalised)
    [b] = scaled.predict(x)
    np.testing.assert_allclose(b.rewards, 100.0 * a.rewards, rtol=1e-4, atol=1e-5)
