"""The four MIL reward models of Early et al. (NeurIPS 2022), streaming and batched.

Holds:
- :class:`InstanceSpaceNN`, :class:`EmbeddingSpaceLSTM`, :class:`InstanceSpaceLSTM`,
  :class:`CSCInstanceSpaceLSTM`: ``forward(x, lengths)`` for whole bags, ``initial_state``
  and ``step`` for streaming, ``predict`` / ``predict_step`` for numpy.
- :class:`EnsembleRewardModel`: K members of one architecture served as one (the mean
  reward; the members' std through ``step_with_std`` and ``predict_with_std``).
- :class:`ModelConfig`, :data:`PRESETS` (``toy``, ``nav2d``, ``lunar``), :func:`build_model`.
- :class:`NormaliserSpec`, :func:`fit_zscore`, :func:`fit_minmax`.
- :func:`save_checkpoint`, :func:`load_checkpoint` (safetensors + JSON, hash-verified,
  never unpickled) and their errors.
- :class:`NumpyStepper`: the streaming step in plain numpy, for single sessions
  (:class:`EnsembleNumpyStepper` for an ensemble).
"""

from spectator import __version__
from spectator.models.architectures import ARCH_TITLES, MODEL_CLASSES, build_model
from spectator.models.checkpoint import (
    ENSEMBLE_VARIANT,
    Checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from spectator.models.checkpoint_format import (
    CheckpointError,
    CheckpointIntegrityError,
    UnsafeCheckpointError,
    read_checkpoint,
    served_name,
)
from spectator.models.config import ARCHITECTURES, Architecture, ModelConfig
from spectator.models.csc_instance_space_lstm import CSCInstanceSpaceLSTM
from spectator.models.embedding_space_lstm import EmbeddingSpaceLSTM
from spectator.models.ensemble import EnsemblePrediction, EnsembleRewardModel
from spectator.models.instance_space_lstm import InstanceSpaceLSTM
from spectator.models.instance_space_nn import InstanceSpaceNN
from spectator.models.mil_reward_model import MILOutput, MILRewardModel, Prediction, StepState
from spectator.models.normaliser import NormaliserSpec, fit_minmax, fit_zscore
from spectator.models.numpy_step import EnsembleNumpyStepper, NumpyStepper
from spectator.models.presets import PRESETS, Preset, get_preset

__all__ = [
    "ARCHITECTURES",
    "ARCH_TITLES",
    "ENSEMBLE_VARIANT",
    "MODEL_CLASSES",
    "PRESETS",
    "Architecture",
    "CSCInstanceSpaceLSTM",
    "Checkpoint",
    "CheckpointError",
    "CheckpointIntegrityError",
    "EmbeddingSpaceLSTM",
    "EnsembleNumpyStepper",
    "EnsemblePrediction",
    "EnsembleRewardModel",
    "InstanceSpaceLSTM",
    "InstanceSpaceNN",
    "MILOutput",
    "MILRewardModel",
    "ModelConfig",
    "NormaliserSpec",
    "NumpyStepper",
    "Prediction",
    "Preset",
    "StepState",
    "UnsafeCheckpointError",
    "__version__",
    "build_model",
    "fit_minmax",
    "fit_zscore",
    "get_preset",
    "load_checkpoint",
    "read_checkpoint",
    "save_checkpoint",
    "served_name",
]
