"""relu_dropout: ReLU then FastDropout as one compiled pass, the same to the bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from spectator.models import ModelConfig, build_model, relu_dropout
from spectator.models.mil_reward_model import FastDropout


def _two_modules(z: torch.Tensor, layer: FastDropout, seed: int) -> torch.Tensor:
    torch.manual_seed(seed)
    return layer(torch.relu(z))


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_equals_relu_then_fast_dropout_forward_and_backward(p: float) -> None:
    layer = FastDropout(p).train()
    x = torch.randn(4, 37, 16)
    a = x.clone().requires_grad_(True)
    b = x.clone().requires_grad_(True)
    grad = torch.randn(4, 37, 16)
    expected = _two_modules(a, layer, 3)
    torch.manual_seed(3)
    got = layer.after_relu(b)
    assert relu_dropout.applies(b)  # the compiled pass ran, not the fallback
    assert torch.equal(got, expected)
    expected.backward(grad)
    got.backward(grad)
    assert a.grad is not None and b.grad is not None
    assert torch.equal(a.grad, b.grad)
    # Both zero where the ReLU or the mask stopped a unit, and only there.
    assert torch.equal(b.grad == 0, expected == 0)


def test_fallback_computes_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    layer = FastDropout(0.3).train()
    z = torch.randn(8, 50)
    draws = layer.draws(11, (8, 50))
    compiled = relu_dropout.relu_dropout(z, draws, layer._threshold, layer.scale)
    monkeypatch.setattr(relu_dropout, "applies", lambda z: False)
    plain = relu_dropout.relu_dropout(z, draws, layer._threshold, layer.scale)
    assert torch.equal(compiled, plain)
    assert torch.equal(plain, torch.relu(z) * torch.from_numpy(layer.mask(11, (8, 50))))


def test_rejects_draws_that_do_not_match() -> None:
    with pytest.raises(ValueError, match="one uint8 draw per element"):
        relu_dropout.relu_dropout(torch.ones(3, 4), np.zeros(11, np.uint8), 26, 1.1)
    with pytest.raises(ValueError, match="one uint8 draw per element"):
        relu_dropout.relu_dropout(torch.ones(3, 4), np.zeros(12, np.float32), 26, 1.1)


def test_eval_mode_and_models_keep_their_modules() -> None:
    """A model's MLPs still hold Linear, ReLU, FastDropout (same names and state), and in eval
    mode the pair is a plain ReLU."""
    model = build_model(ModelConfig.from_preset("csc", "nav2d"))
    kinds = [type(m) for m in model.encoder]
    assert kinds[:3] == [nn.Linear, nn.ReLU, FastDropout]
    x = torch.randn(2, 5, 2)
    model.eval()
    plain = x
    for m in model.encoder:
        plain = m(plain)
    assert torch.equal(model.encoder(x), plain)
    model.train()
    torch.manual_seed(0)
    fused = model.encoder(x)
    torch.manual_seed(0)
    plain = x
    for m in model.encoder:
        plain = m(plain)
    assert torch.equal(fused, plain)
