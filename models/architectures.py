"""The four architectures by name: :data:`MODEL_CLASSES` and :func:`build_model`."""

from __future__ import annotations

from spectator.models.config import Architecture, ModelConfig
from spectator.models.csc_instance_space_lstm import CSCInstanceSpaceLSTM
from spectator.models.embedding_space_lstm import EmbeddingSpaceLSTM
from spectator.models.instance_space_lstm import InstanceSpaceLSTM
from spectator.models.instance_space_nn import InstanceSpaceNN
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["ARCH_TITLES", "MODEL_CLASSES", "build_model"]

MODEL_CLASSES: dict[Architecture, type[MILRewardModel]] = {
    "isnn": InstanceSpaceNN,
    "emb": EmbeddingSpaceLSTM,
    "ins": InstanceSpaceLSTM,
    "csc": CSCInstanceSpaceLSTM,
}

ARCH_TITLES: dict[Architecture, str] = {
    "isnn": "Instance Space NN",
    "emb": "Embedding Space LSTM",
    "ins": "Instance Space LSTM",
    "csc": "CSC Instance Space LSTM",
}


def build_model(config: ModelConfig) -> MILRewardModel:
    """A freshly initialised model for ``config``."""
    return MODEL_CLASSES[config.arch](config)
