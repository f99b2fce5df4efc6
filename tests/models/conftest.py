"""Model fixtures: every architecture × preset, with non-trivial weights and normalisers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from spectator.models import (
    ARCHITECTURES,
    PRESETS,
    MILRewardModel,
    ModelConfig,
    NormaliserSpec,
    build_model,
)

CASES = list(itertools.product(ARCHITECTURES, sorted(PRESETS)))
CASE_IDS = [f"{a}-{p}" for a, p in CASES]


def make_model(arch: str, preset: str, seed: int = 0) -> MILRewardModel:
    """A model whose every parameter (h0/c0 included) is perturbed from its initialisation,
    so no property holds by accident of zero initial states or biases."""
    dim = PRESETS[preset].obs_dim
    gen = np.random.default_rng(seed)
    normaliser = NormaliserSpec(
        "zscore" if preset != "lunar" else "minmax",
        tuple(gen.normal(0, 1, dim).tolist()),
        tuple(gen.uniform(0.5, 2.0, dim).tolist()),
    )
    config = ModelConfig.from_preset(
        arch,  # type: ignore[arg-type]
        preset,
        normaliser=normaliser,
        label_scale=100.0 if preset == "lunar" else 1.0,
    )
    torch.manual_seed(seed)
    model = build_model(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.2)
    return model.eval()


@pytest.fixture(params=CASES, ids=CASE_IDS)
def model(request: pytest.FixtureRequest) -> MILRewardModel:
    arch, preset = request.param
    return make_model(arch, preset)
