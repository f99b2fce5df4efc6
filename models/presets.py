"""Layer sizes of the architectures of Early et al. 2022 (appendix tables A2–A5, A8–A11, A13–A16).

Holds :class:`Preset` and :data:`PRESETS` (``toy``, ``nav2d``, ``lunar``). A preset fixes the
encoder and head widths, the LSTM hidden size, dropout and the output activation; the
observation dimension comes from the task and is checked against the preset's default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["PRESETS", "OutputActivation", "Preset", "get_preset"]

OutputActivation = Literal["identity", "leaky_relu"]


@dataclass(frozen=True)
class Preset:
    """Sizes shared by the four architectures of one task family.

    Attributes:
        name: preset name.
        obs_dim: the observation size the paper used with this preset.
        encoder: widths of the encoder's FC + ReLU layers (input excluded).
        head: widths of the head's hidden FC + ReLU layers; a final linear layer to 1 follows.
        hidden_size: LSTM hidden size (2 everywhere, so h can be plotted and appended to
            an agent's observation).
        dropout: dropout after every hidden FC + ReLU layer.
        output_activation: applied to the head's scalar output.
        leaky_slope: negative slope when ``output_activation`` is ``leaky_relu``.
    """

    name: str
    obs_dim: int
    encoder: tuple[int, ...]
    head: tuple[int, ...]
    hidden_size: int = 2
    dropout: float = 0.0
    output_activation: OutputActivation = "identity"
    leaky_slope: float = 0.0


PRESETS: dict[str, Preset] = {
    # Tables A2–A5: FE 2→2 (FC + ReLU), HN a single FC to 1, no dropout.
    "toy": Preset(name="toy", obs_dim=2, encoder=(2,), head=()),
    # Tables A8–A11: FE 2→64→32→32, HN →32→16→1, dropout 0.1 on every hidden layer.
    "nav2d": Preset(name="nav2d", obs_dim=2, encoder=(64, 32, 32), head=(32, 16), dropout=0.1),
    # Tables A13–A16: FE 8→128→64→64, HN →64→32→1, LeakyReLU(1e-6) on the output (appendix E.5).
    "lunar": Preset(
        name="lunar",
        obs_dim=8,
        encoder=(128, 64, 64),
        head=(64, 32),
        output_activation="leaky_relu",
        leaky_slope=1e-6,
    ),
}


def get_preset(name: str) -> Preset:
    """Returns the preset called ``name`` or raises ``KeyError`` listing the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        known = ", ".join(sorted(PRESETS))
        raise KeyError(f"unknown preset {name!r}: choose one of {known}") from None
