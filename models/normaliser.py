"""Input normalisation that travels with a checkpoint.

Holds :class:`NormaliserSpec` (the statistics, JSON-serialisable), the fitting functions
:func:`fit_zscore` and :func:`fit_minmax` (numpy, training split only), and
:class:`InputNormaliser`, the torch module that applies a spec inside the model.

Both kinds are stored as ``x_n = (x - shift) / scale``: z-score uses the mean and standard
deviation; min-max to [−0.5, 0.5] (Lunar Lander, Early et al. 2022, appendix E.4) uses the
range's midpoint and width.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

__all__ = ["InputNormaliser", "NormaliserKind", "NormaliserSpec", "fit_minmax", "fit_zscore"]

NormaliserKind = Literal["identity", "zscore", "minmax"]

# A feature that never varies in the training split (a leg contact that never fired, say)
# keeps scale 1 rather than dividing by ~0.
_MIN_SCALE = 1e-8


@dataclass(frozen=True)
class NormaliserSpec:
    """Per-feature ``shift`` and ``scale``; ``kind`` records how they were fitted."""

    kind: NormaliserKind = "identity"
    shift: tuple[float, ...] = field(default_factory=tuple)
    scale: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if len(self.shift) != len(self.scale):
            raise ValueError(
                f"normaliser shift has {len(self.shift)} values but scale has {len(self.scale)}"
            )
        if any(not np.isfinite(v) for v in (*self.shift, *self.scale)):
            raise ValueError("normaliser statistics must be finite")
        if any(s <= 0 for s in self.scale):
            raise ValueError("normaliser scales must be positive")

    @classmethod
    def identity(cls, dim: int) -> NormaliserSpec:
        return cls("identity", (0.0,) * dim, (1.0,) * dim)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "shift": list(self.shift), "scale": list(self.scale)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NormaliserSpec:
        return cls(
            kind=data["kind"],
            shift=tuple(float(v) for v in data["shift"]),
            scale=tuple(float(v) for v in data["scale"]),
        )


def _flatten(observations: NDArray[Any] | Sequence[NDArray[Any]]) -> NDArray[np.float64]:
    if isinstance(observations, np.ndarray):
        flat = observations.reshape(-1, observations.shape[-1])
    else:
        arrays = [np.asarray(o) for o in observations]
        flat = np.concatenate([a.reshape(-1, a.shape[-1]) for a in arrays])
    flat = flat.astype(np.float64)
    if flat.shape[0] == 0:
        raise ValueError("cannot fit a normaliser on no observations")
    if not np.isfinite(flat).all():
        raise ValueError("cannot fit a normaliser on observations with NaN or inf")
    return flat


def _safe_scale(scale: NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(float(s) if s > _MIN_SCALE else 1.0 for s in scale)


def fit_zscore(observations: NDArray[Any] | Sequence[NDArray[Any]]) -> NormaliserSpec:
    """Mean / standard deviation per feature over every step of ``observations`` (…, D).

    Pass only the training split's *valid* steps (no padding).
    """
    flat = _flatten(observations)
    return NormaliserSpec("zscore", tuple(float(m) for m in flat.mean(0)), _safe_scale(flat.std(0)))


def fit_minmax(observations: NDArray[Any] | Sequence[NDArray[Any]]) -> NormaliserSpec:
    """Linear map of each feature's training range onto [−0.5, 0.5] (appendix E.4)."""
    flat = _flatten(observations)
    lo, hi = flat.min(0), flat.max(0)
    return NormaliserSpec("minmax", tuple(float(m) for m in (lo + hi) / 2), _safe_scale(hi - lo))


class InputNormaliser(nn.Module):
    """Applies a :class:`NormaliserSpec`; its buffers are rebuilt from the checkpoint metadata."""

    shift: Tensor
    scale: Tensor

    def __init__(self, spec: NormaliserSpec) -> None:
        super().__init__()
        self.spec = spec
        # Not persistent: the metadata is the single source of these numbers.
        self.register_buffer(
            "shift", torch.tensor(spec.shift, dtype=torch.float32), persistent=False
        )
        self.register_buffer(
            "scale", torch.tensor(spec.scale, dtype=torch.float32), persistent=False
        )

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.shift) / self.scale
