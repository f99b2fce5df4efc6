"""Instance Space NN (Early et al. 2022, appendix tables A2, A8, A13): r_t = head(e_t), no
memory: the Markovian baseline."""

from __future__ import annotations

from typing import ClassVar

from torch import Tensor

from spectator.models.config import Architecture
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["InstanceSpaceNN"]


class InstanceSpaceNN(MILRewardModel):
    """Per-step rewards from the encoder embedding alone; the return is their sum."""

    arch: ClassVar[Architecture] = "isnn"
    uses_lstm: ClassVar[bool] = False

    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        return embedding_size

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        return e
