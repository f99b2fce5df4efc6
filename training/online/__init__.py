"""The online loop: an agent and its non-Markovian reward model learning together from few
labels (``spectator loop``; docs/guide/loop.md).

The service already has every part: recorded episodes, label intake, ``GET /v1/queries``,
gated retraining, hot reload and version pinning, stateless rescoring. This package joins
them around a Stable-Baselines3 agent: :func:`run_loop` (or :class:`OnlineLoop`) runs one
loop from a :class:`LoopConfig`; the labellers (:class:`OracleLabeller` with the label
forms' noise models, :class:`HTTPCallbackLabeller`, :class:`PeopleLabeller`) are pluggable;
the loop's state is durable, so a killed loop resumes without losing or repeating a label.
Importing it loads Stable-Baselines3 (and torch), as ``spectator.client.sb3`` does.
"""

from spectator.training.online.config import LoopConfig, LoopConfigError
from spectator.training.online.labellers import (
    HTTPCallbackLabeller,
    Labeller,
    LabellerUnavailableError,
    OracleLabeller,
    PeopleLabeller,
    PreferenceNoise,
    Query,
    RatingNoise,
    ReturnNoise,
    builtin_return_fn,
    parse_noise,
)
from spectator.training.online.loop import LoopSummary, OnlineLoop, run_loop
from spectator.training.online.replay import EpisodeReplayBuffer, RelabelResult
from spectator.training.online.state import LoopState, StatusLog
from spectator.training.online.versioned_reward import Episode, LoopVecReward

__all__ = [
    "Episode",
    "EpisodeReplayBuffer",
    "HTTPCallbackLabeller",
    "Labeller",
    "LabellerUnavailableError",
    "LoopConfig",
    "LoopConfigError",
    "LoopState",
    "LoopSummary",
    "LoopVecReward",
    "OnlineLoop",
    "OracleLabeller",
    "PeopleLabeller",
    "PreferenceNoise",
    "Query",
    "RatingNoise",
    "RelabelResult",
    "ReturnNoise",
    "StatusLog",
    "builtin_return_fn",
    "parse_noise",
    "run_loop",
]
