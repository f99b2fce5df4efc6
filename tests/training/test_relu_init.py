"""calibrate_encoder: every encoder ReLU unit starts active on the asked fraction."""

from __future__ import annotations

import pytest
import torch

from spectator.models import ModelConfig, build_model
from spectator.models.normaliser import fit_zscore
from spectator.training.relu_init import calibrate_encoder


@pytest.mark.parametrize("preset", ["toy", "nav2d"])
def test_units_start_active_on_the_asked_fraction(preset: str) -> None:
    torch.manual_seed(4)  # seed 4 leaves a toy unit silent on every step by default
    steps = torch.rand(5000, 2) * torch.tensor([1.0, 2.0]) - 0.5
    config = ModelConfig.from_preset("csc", preset, normaliser=fit_zscore(steps.numpy()))
    model = build_model(config)
    weights = [m.weight.clone() for m in model.encoder if isinstance(m, torch.nn.Linear)]
    calibrate_encoder(model, steps, 0.9)
    model.eval()  # dropout off: it would hide the calibrated activity
    z = model.normaliser(steps)
    with torch.no_grad():
        for layer in model.encoder:
            z = layer(z)
            if isinstance(layer, torch.nn.ReLU):
                active = (z > 0).float().mean(0)
                assert torch.all((active - 0.9).abs() < 0.01), active
    after = [m.weight for m in model.encoder if isinstance(m, torch.nn.Linear)]
    assert all(torch.equal(a, b) for a, b in zip(weights, after, strict=True))


def test_rejects_a_bad_fraction() -> None:
    model = build_model(ModelConfig.from_preset("csc", "toy"))
    with pytest.raises(ValueError, match="fraction"):
        calibrate_encoder(model, torch.zeros(10, 2), 0.0)
