"""CSC Instance Space LSTM: r_t = head([e_t ; h_t]).

The concatenated skip connection (Early et al. 2022, appendix tables A5, A11, A16) gives the head
the encoder embedding e_t (not the raw observation) beside the hidden state, so the LSTM only has to
carry what the current state does not show. The toy table A5 lists the head input as b × 2; the
concatenation makes it 4 (E + H), and we follow the concatenation.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from spectator.models.config import Architecture
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["CSCInstanceSpaceLSTM"]


class CSCInstanceSpaceLSTM(MILRewardModel):
    """Rewards from the embedding and the hidden state together."""

    arch: ClassVar[Architecture] = "csc"

    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        return embedding_size + hidden_size

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        return torch.cat((e, h), dim=-1)  # …, E+H
