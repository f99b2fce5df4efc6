"""FusedAdam against torch.optim.Adam(fused=True): the same kernel on the same tensors."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from spectator.training.adam import FusedAdam, fused_adam_applies


def _params(seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    shapes = [(5, 3), (3,), (4, 4, 2), (1,)]
    return [torch.randn(s, generator=g).requires_grad_(True) for s in shapes]


def _grads(step: int, params: list[torch.Tensor], skip: int | None) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if i == skip else torch.randn(p.shape, generator=g) * (i + 1)


def test_steps_are_bit_identical_to_torch_fused_adam() -> None:
    ours, theirs = _params(0), _params(0)
    lr = 3e-3
    opt = FusedAdam([{"params": ours[:2]}, {"params": ours[2:], "weight_decay": 0.0}],
                    lr=lr, weight_decay=1e-2)  # fmt: skip
    ref = torch.optim.Adam([{"params": theirs[:2]}, {"params": theirs[2:], "weight_decay": 0.0}],
                           lr=lr, weight_decay=1e-2, fused=True)  # fmt: skip
    for step in range(12):
        # The last parameter has no gradient for the first steps: its state starts late.
        skip = 3 if step < 4 else (1 if step == 7 else None)
        for group_a, group_b in zip(opt.param_groups, ref.param_groups, strict=True):
            group_a["lr"] = group_b["lr"] = lr * (1 - step / 20)  # a schedule, as training sets
        _grads(step, ours, skip)
        _grads(step, theirs, skip)
        opt.step()
        ref.step()
        opt.zero_grad(set_to_none=True)
        ref.zero_grad(set_to_none=True)
        for a, b in zip(ours, theirs, strict=True):
            assert torch.equal(a, b)
            assert a.grad is None
    # The late parameter took 8 steps, the others 12 (one skipped once: 11).
    assert [float(opt.state[id(p)][2]) for p in ours] == [12.0, 11.0, 12.0, 8.0]


def test_it_moves_parameters_downhill() -> None:
    w = torch.tensor([3.0, -2.0], requires_grad=True)
    opt = FusedAdam([{"params": [w]}], lr=0.1)
    for _ in range(200):
        opt.zero_grad()
        (w**2).sum().backward()  # type: ignore[no-untyped-call]
        opt.step()
    assert float(w.detach().abs().max()) < 0.05


def test_it_refuses_what_it_does_not_take() -> None:
    assert not fused_adam_applies([torch.zeros(2, dtype=torch.float64)])
    with pytest.raises(ValueError, match="float32 CPU"):
        FusedAdam([{"params": [torch.zeros(2, dtype=torch.float64, requires_grad=True)]}], lr=1.0)
    p = torch.zeros(2, requires_grad=True)
    with pytest.raises(ValueError, match="more than one group"):
        FusedAdam([{"params": [p]}, {"params": [p]}], lr=1.0)


def test_training_in_a_fresh_process_leaves_torch_dynamo_unimported() -> None:
    """What the optimiser is for: train_model does not pay torch._dynamo's import."""
    code = (
        "import sys, numpy as np\n"
        "from spectator.models import ModelConfig, build_model\n"
        "from spectator.training.bags import Bags\n"
        "from spectator.training.mil_training import TrainConfig, train_model\n"
        "rng = np.random.default_rng(0)\n"
        "obs = rng.random((16, 5, 2)).astype(np.float32)\n"
        "rewards = obs[..., 0].copy()\n"
        "bags = Bags(obs, np.full(16, 5), rewards.sum(1), rewards)\n"
        "model = build_model(ModelConfig.from_preset('csc', 'toy'))\n"
        "train_model(model, bags, bags, TrainConfig(lr=1e-2, batch_size=8, max_epochs=2,"
        " patience=2))\n"
        "assert 'torch._dynamo' not in sys.modules, 'torch._dynamo was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
