"""Helpers the service tests import: tiny perturbed models, the architectures, a fake clock."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from spectator.models import MILRewardModel, ModelConfig, NormaliserSpec, build_model

__all__ = ["ARCHS", "AppFactory", "FakeClock", "make_model"]

#: ``make_client(clock=None, **settings) -> TestClient`` (the conftest fixture).
AppFactory = Callable[..., Any]

ARCHS = ("isnn", "emb", "ins", "csc")


def make_model(
    arch: str, preset: str = "toy", seed: int = 0, obs_names: tuple[str, ...] = ()
) -> MILRewardModel:
    """A model with every parameter perturbed (h0, c0 too), so nothing holds by accident."""
    gen = np.random.default_rng(seed)
    dim = 2 if preset != "lunar" else 8
    config = ModelConfig.from_preset(
        arch,  # type: ignore[arg-type]
        preset,
        obs_names=obs_names or tuple(f"x{i}" for i in range(dim)),
        normaliser=NormaliserSpec(
            "zscore",
            tuple(gen.normal(0, 1, dim).tolist()),
            tuple(gen.uniform(0.5, 2, dim).tolist()),
        ),
    )
    torch.manual_seed(seed)
    model = build_model(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    return model.eval()


class FakeClock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1_700_000_000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds
