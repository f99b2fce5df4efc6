"""Adam for float32 CPU parameters without ``torch.optim``'s first-use import cost.

``torch.optim.Optimizer.add_param_group`` is wrapped by ``torch._disable_dynamo``, which
imports ``torch._dynamo`` the first time any optimiser is built: 2.2 s on one CPU thread here
(3.4 s with the other core busy), paid by every ``spectator train`` and every retrain in a
fresh process, where a small model's whole training takes seconds. :class:`FusedAdam` calls
the kernel that ``torch.optim.Adam(fused=True)`` calls (``torch._fused_adam_``), on the same
tensors in the same order, so a step is bit-identical to it (tests/training/test_adam.py);
it only keeps what :func:`~spectator.training.mil_training.train_model` uses: parameter
groups with their own ``lr`` and ``weight_decay``, ``zero_grad`` and ``step``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["FusedAdam", "fused_adam_applies"]


def fused_adam_applies(params: Iterable[torch.Tensor]) -> bool:
    """Whether :class:`FusedAdam` takes these parameters: float32 on the CPU, every one."""
    return all(p.device.type == "cpu" and p.dtype == torch.float32 for p in params)


class FusedAdam:
    """Adam (L2 weight decay added to the gradient, as ``torch.optim.Adam``) over groups
    ``{"params": [...], "lr"?, "weight_decay"?}``; a parameter without a gradient is skipped
    and its state made on its first gradient, as torch's optimisers do."""

    def __init__(
        self,
        groups: Iterable[dict[str, Any]],
        *,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        self.param_groups: list[dict[str, Any]] = []
        seen: set[int] = set()
        for group in groups:
            params = list(group["params"])
            if not fused_adam_applies(params):
                raise ValueError("FusedAdam takes float32 CPU parameters only")
            if any(id(p) in seen for p in params):
                raise ValueError("a parameter is in more than one group")
            seen.update(id(p) for p in params)
            self.param_groups.append({
                "params": params,
                "lr": float(group.get("lr", lr)),
                "weight_decay": float(group.get("weight_decay", weight_decay)),
                "betas": betas,
                "eps": eps,
            })  # fmt: skip
        # Per parameter: (exp_avg, exp_avg_sq, step as a float32 scalar tensor).
        self.state: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                if set_to_none:
                    p.grad = None
                else:
                    p.grad.detach_().zero_()

    @torch.no_grad()
    def step(self) -> None:
        for group in self.param_groups:
            params, grads, avgs, avg_sqs, steps = [], [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                if p.grad.is_sparse:
                    raise RuntimeError("FusedAdam does not take sparse gradients")
                state = self.state.get(id(p))
                if state is None:
                    state = (
                        torch.zeros_like(p, memory_format=torch.preserve_format),
                        torch.zeros_like(p, memory_format=torch.preserve_format),
                        torch.tensor(0.0, dtype=torch.float32),
                    )
                    self.state[id(p)] = state
                params.append(p)
                grads.append(p.grad)
                avgs.append(state[0])
                avg_sqs.append(state[1])
                steps.append(state[2])
            if not params:
                continue
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                params,
                grads,
                avgs,
                avg_sqs,
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=beta1,
                beta2=beta2,
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )
