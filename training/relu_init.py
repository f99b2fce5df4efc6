"""Data-dependent start for the encoder's ReLU units: :func:`calibrate_encoder`.

Why: the toy preset's encoder has two ReLU units fed by normalised observations. With
torch's default initialisation a unit can start silent on every training step (seed 4 did
on Toggle, Push and Dial) or nearly so, and a silent unit gets no gradient: the run then
sits on a plateau that early stopping cannot leave (toy runs with one dead unit ended at
return MSE 0.66 on Toggle and 2.2 on Push, against 2e-5 and 0.04 for the others).
Shifting each unit's bias so that it starts active on a set fraction of the training
steps (in the spirit of data-dependent initialisation, Krähenbühl et al. 2016) keeps the
weights' random directions and only moves the thresholds. No label is read.
"""

from __future__ import annotations

import torch
from torch import nn

from spectator.models import MILRewardModel

__all__ = ["calibrate_encoder"]


@torch.no_grad()
def calibrate_encoder(model: MILRewardModel, steps: torch.Tensor, active: float) -> list[float]:
    """Moves every encoder ReLU unit's bias so it is active on ``active`` of ``steps``.

    ``steps`` are raw observations (N, D) from the training split. Layers are calibrated in
    order, each on the previous layer's calibrated output. Returns, per unit of every layer,
    the fraction of ``steps`` it was active on before calibration (for logging).
    """
    if not 0.0 < active <= 1.0:
        raise ValueError(f"active must be a fraction in (0, 1], got {active}")
    z = model.normaliser(steps)  # N,D
    before: list[float] = []
    layers = list(model.encoder)
    for i, layer in enumerate(layers):
        if isinstance(layer, nn.Linear):
            pre = layer(z)  # N,E
            if i + 1 < len(layers) and isinstance(layers[i + 1], nn.ReLU):
                before += (pre > 0).float().mean(0).tolist()
                # Units are active where pre > q: the (1 - active) quantile becomes zero.
                q = torch.quantile(pre, 1.0 - active, dim=0) if active < 1.0 else pre.amin(0)
                layer.bias.sub_(q)
                pre = pre - q
            z = pre
        elif isinstance(layer, nn.ReLU):
            z = torch.relu(z)
    return before
