"""Embedding Space LSTM (Early et al. 2022, appendix tables A3, A9, A14): the head reads h_t
and predicts the return so far, C_t; the reward of step t is C_t − C_{t−1} with C_{−1} = 0,
and the bag return is C_T."""

from __future__ import annotations

from typing import ClassVar

from torch import Tensor

from spectator.models.config import Architecture
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["EmbeddingSpaceLSTM"]


class EmbeddingSpaceLSTM(MILRewardModel):
    """The baseline LSTM: pools the bag into its final hidden state."""

    arch: ClassVar[Architecture] = "emb"
    cumulative: ClassVar[bool] = True

    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        return hidden_size

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        return h
