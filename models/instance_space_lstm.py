"""Instance Space LSTM (Early et al. 2022, appendix tables A4, A10, A15): r_t = head(h_t);
the return is Σ r_t."""

from __future__ import annotations

from typing import ClassVar

from torch import Tensor

from spectator.models.config import Architecture
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["InstanceSpaceLSTM"]


class InstanceSpaceLSTM(MILRewardModel):
    """Rewards from the hidden state alone."""

    arch: ClassVar[Architecture] = "ins"

    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        return hidden_size

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        return h
