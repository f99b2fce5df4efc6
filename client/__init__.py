"""Client of the Spectator reward service: httpx, numpy and gymnasium, never torch.

Holds:

- :class:`RewardClient` / :class:`AsyncRewardClient`: the HTTP API (models, sessions,
  vector steps, stateless scoring, labels), with timeouts, retries that resend the same
  step index, and problem+json errors mapped onto :mod:`spectator.client.errors`.
- :class:`Session` / :class:`AsyncSession`: one episode; recovers a lost or expired
  session by replaying the episode into a new one. ``Session.send`` returns a
  :class:`PendingStep` (and ``RewardClient.send_vector`` a :class:`PendingVectorStep`):
  the request leaves at once, ``result()`` reads the answer later.
- Tasks, stored episodes and labels by task: ``create_task``, ``tasks``, ``task``,
  ``add_episodes``, ``label_task``, ``label_episode``, ``label_batch`` on both clients, and
  :class:`EpisodeRecorder`, a gymnasium ``Wrapper`` that stores an environment's episodes
  (labelled or not) as episodes of a task; ``queries``, the stored episodes (or pairs) most
  worth labelling next (:class:`QueryResult`).
- :class:`RemoteReward`: a gymnasium ``Wrapper`` that replaces the reward with a served
  model's and appends its hidden state to the observation (timing:
  :mod:`spectator.client.reward_wrapper`); :class:`VectorRemoteReward` for gymnasium vector envs.
- ``spectator.client.sb3.VecRemoteReward``: the Stable-Baselines3 ``VecEnvWrapper`` (import it
  from ``spectator.client.sb3``; it is not loaded here, so ``import spectator.client`` needs
  no SB3 and no torch).
- The exceptions (tree in :mod:`spectator.client.errors`), :class:`RetryPolicy`, the result types,
  and :class:`KeepAliveTransport` (the lean HTTP/1.1 transport used for ``http://``).

``SPECTATOR_URL`` sets the default server (else ``http://127.0.0.1:8000``) and
``SPECTATOR_TOKEN`` the default bearer token.

Example (it needs a running server, so it is not a doctest)::

    from spectator.client import RemoteReward
    from spectator.tasks import make_env
    env = RemoteReward(make_env("key"), "key-csc")   # reward from the served model
"""

from spectator import __version__
from spectator.client.async_reward_client import AsyncRewardClient, AsyncSession
from spectator.client.episode_recorder import EpisodeRecorder, RecordedEpisode
from spectator.client.errors import (
    SESSION_LOST,
    APIError,
    Conflict,
    LabelConflict,
    ModelNotFound,
    ModelVersionRetired,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    RequestError,
    RequestTimeout,
    ServerError,
    ServiceUnavailable,
    SessionConflict,
    SessionExpired,
    SessionNotFound,
    SpectatorError,
    TransportError,
    Unauthorized,
    ValidationError,
)
from spectator.client.keepalive_transport import KeepAliveTransport
from spectator.client.pending_call import PendingStep, PendingVectorStep, VectorStepResult
from spectator.client.remote_reward import RemoteReward
from spectator.client.retry_policy import RetryPolicy
from spectator.client.reward_client import DEFAULT_TIMEOUT, RewardClient
from spectator.client.reward_wrapper import RewardModelWrapper, SpectatorInfo
from spectator.client.session import Session
from spectator.client.vector_remote_reward import VectorRemoteReward
from spectator.client.wire import (
    DEFAULT_URL,
    EpisodeProposal,
    ModelInfo,
    ModelVersion,
    PairProposal,
    QueryResult,
    ScoredTrajectories,
    StepResult,
)

__all__ = [
    "DEFAULT_TIMEOUT",
    "DEFAULT_URL",
    "SESSION_LOST",
    "APIError",
    "AsyncRewardClient",
    "AsyncSession",
    "Conflict",
    "EpisodeProposal",
    "EpisodeRecorder",
    "KeepAliveTransport",
    "LabelConflict",
    "ModelInfo",
    "ModelNotFound",
    "ModelVersion",
    "ModelVersionRetired",
    "NotFound",
    "PairProposal",
    "PayloadTooLarge",
    "PendingStep",
    "PendingVectorStep",
    "QueryResult",
    "RateLimited",
    "RecordedEpisode",
    "RemoteReward",
    "RequestError",
    "RequestTimeout",
    "RetryPolicy",
    "RewardClient",
    "RewardModelWrapper",
    "ScoredTrajectories",
    "ServerError",
    "ServiceUnavailable",
    "Session",
    "SessionConflict",
    "SessionExpired",
    "SessionNotFound",
    "SpectatorError",
    "SpectatorInfo",
    "StepResult",
    "TransportError",
    "Unauthorized",
    "ValidationError",
    "VectorRemoteReward",
    "VectorStepResult",
    "__version__",
]
