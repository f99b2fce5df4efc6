"""FastDropout: the drop rate, the inverted scaling, eval mode and seeding."""

from __future__ import annotations

import pytest
import torch

from spectator.models.mil_reward_model import FastDropout


def test_drop_rate_and_scaling() -> None:
    torch.manual_seed(0)
    layer = FastDropout(0.1).train()
    out = layer(torch.ones(400, 500))
    assert layer.rate == 26 / 256  # p rounded to a multiple of 1/256
    dropped = float((out == 0).float().mean())
    assert dropped == pytest.approx(layer.rate, abs=0.003)
    assert torch.allclose(out[out != 0], torch.tensor(1 / (1 - layer.rate)))
    assert float(out.mean()) == pytest.approx(1.0, abs=0.005)


def test_eval_mode_and_zero_rate_are_identity() -> None:
    x = torch.randn(8, 16)
    assert torch.equal(FastDropout(0.5).eval()(x), x)
    assert torch.equal(FastDropout(0.0).train()(x), x)


def test_torch_seed_makes_masks_reproducible_and_gradients_flow() -> None:
    layer = FastDropout(0.3).train()
    x = torch.ones(64, 32, requires_grad=True)
    torch.manual_seed(7)
    a = layer(x)
    torch.manual_seed(7)
    b = layer(x)
    c = layer(x)
    assert torch.equal(a, b)
    assert not torch.equal(b, c)
    a.sum().backward()
    assert torch.equal(x.grad != 0, a != 0)


def test_rejects_bad_rate() -> None:
    with pytest.raises(ValueError, match="dropout"):
        FastDropout(1.0)
