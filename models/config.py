"""What it takes to rebuild a model: :class:`ModelConfig` and the architecture names.

A checkpoint stores a ``ModelConfig`` as JSON beside the weights, so ``load`` rebuilds the
exact network without guessing (the sizes are resolved from the preset at creation time and
stored, so a later change to a preset never changes an existing checkpoint).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal, get_args

from spectator.models.normaliser import NormaliserSpec
from spectator.models.presets import OutputActivation, get_preset

__all__ = ["ARCHITECTURES", "Architecture", "ModelConfig"]

Architecture = Literal["isnn", "emb", "ins", "csc"]
ARCHITECTURES: tuple[Architecture, ...] = get_args(Architecture)


@dataclass(frozen=True)
class ModelConfig:
    """Constructor arguments of a MIL reward model.

    Attributes:
        arch: ``isnn`` (Instance Space NN), ``emb`` (Embedding Space LSTM), ``ins``
            (Instance Space LSTM) or ``csc`` (CSC Instance Space LSTM).
        preset: the preset the sizes came from (informational once resolved).
        obs_dim: observation size D.
        obs_names: one name per observation feature.
        encoder: encoder widths; ``head``: head hidden widths; the rest as in ``Preset``.
        normaliser: input statistics, applied inside the model.
        label_scale: model outputs are multiplied by this (Lunar Lander trains on labels
            ÷100 and serves ×100), so predictions are in the task's own units.
    """

    arch: Architecture
    preset: str
    obs_dim: int
    obs_names: tuple[str, ...]
    encoder: tuple[int, ...]
    head: tuple[int, ...]
    hidden_size: int
    dropout: float
    output_activation: OutputActivation
    leaky_slope: float
    normaliser: NormaliserSpec = field(default_factory=NormaliserSpec)
    label_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.arch not in ARCHITECTURES:
            raise ValueError(
                f"unknown architecture {self.arch!r}: choose one of {', '.join(ARCHITECTURES)}"
            )
        if self.obs_dim < 1:
            raise ValueError(f"obs_dim must be at least 1, got {self.obs_dim}")
        if len(self.obs_names) != self.obs_dim:
            raise ValueError(
                f"obs_names has {len(self.obs_names)} names for an observation of length "
                f"{self.obs_dim}"
            )
        if not self.normaliser.shift:
            object.__setattr__(self, "normaliser", NormaliserSpec.identity(self.obs_dim))
        if len(self.normaliser.shift) != self.obs_dim:
            raise ValueError(
                f"normaliser has {len(self.normaliser.shift)} features, model observes "
                f"{self.obs_dim}"
            )
        if not (self.label_scale > 0):
            raise ValueError(f"label_scale must be positive, got {self.label_scale}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @classmethod
    def from_preset(
        cls,
        arch: Architecture,
        preset: str,
        *,
        obs_dim: int | None = None,
        obs_names: tuple[str, ...] | None = None,
        normaliser: NormaliserSpec | None = None,
        label_scale: float = 1.0,
    ) -> ModelConfig:
        """Resolves ``preset``'s sizes; ``obs_dim`` defaults to the preset's."""
        p = get_preset(preset)
        dim = p.obs_dim if obs_dim is None else obs_dim
        names = obs_names if obs_names is not None else tuple(f"x{i}" for i in range(dim))
        return cls(
            arch=arch,
            preset=p.name,
            obs_dim=dim,
            obs_names=tuple(names),
            encoder=p.encoder,
            head=p.head,
            hidden_size=p.hidden_size,
            dropout=p.dropout,
            output_activation=p.output_activation,
            leaky_slope=p.leaky_slope,
            normaliser=normaliser or NormaliserSpec.identity(dim),
            label_scale=label_scale,
        )

    def with_normaliser(self, normaliser: NormaliserSpec) -> ModelConfig:
        return replace(self, normaliser=normaliser)

    def to_dict(self) -> dict[str, Any]:
        return {
            "arch": self.arch,
            "preset": self.preset,
            "obs_dim": self.obs_dim,
            "obs_names": list(self.obs_names),
            "encoder": list(self.encoder),
            "head": list(self.head),
            "hidden_size": self.hidden_size,
            "dropout": self.dropout,
            "output_activation": self.output_activation,
            "leaky_slope": self.leaky_slope,
            "normaliser": self.normaliser.to_dict(),
            "label_scale": self.label_scale,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        return cls(
            arch=data["arch"],
            preset=str(data["preset"]),
            obs_dim=int(data["obs_dim"]),
            obs_names=tuple(str(n) for n in data["obs_names"]),
            encoder=tuple(int(v) for v in data["encoder"]),
            head=tuple(int(v) for v in data["head"]),
            hidden_size=int(data["hidden_size"]),
            dropout=float(data["dropout"]),
            output_activation=data["output_activation"],
            leaky_slope=float(data["leaky_slope"]),
            normaliser=NormaliserSpec.from_dict(data["normaliser"]),
            label_scale=float(data["label_scale"]),
        )
