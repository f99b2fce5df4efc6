"""Request and response bodies of the HTTP API (pydantic), as docs/guide/service.md names them.

Requests are validated by FastAPI against these models; observations arrive as JSON numbers
and are checked again against the model (length, finiteness in float32) by
:meth:`spectator.service.served_model.ServedModel.observations`, which knows what the model
observes. Responses are built as plain dicts and serialised with orjson (the hot path skips
response validation); the response models here document them in ``/docs``.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from spectator.service.labels.episode_schemas import EpisodeInfo
from spectator.service.labels.feedback_schemas import PreferenceInfo, RatingInfo
from spectator.service.labels.label_schemas import LabelInfo, TaskLabelInfo

__all__ = [
    "CreateSession",
    "EnsembleStepResponse",
    "EpisodeBatchAnswer",
    "LabelBatchAnswer",
    "ModelDetail",
    "ModelList",
    "ModelSummary",
    "PreferenceBatchAnswer",
    "Problem",
    "RatingBatchAnswer",
    "ReloadReport",
    "RewardsRequest",
    "RewardsResponse",
    "SessionCreated",
    "SessionInfo",
    "SessionSummary",
    "StepRequest",
    "StepResponse",
    "VectorItem",
    "VectorItemResult",
    "VectorStepRequest",
    "VectorStepResponse",
]

Observation = list[float]


class _Body(BaseModel):
    # strict: JSON true is not the number 1, nor 0 the boolean false, as the schema says.
    model_config = ConfigDict(extra="forbid", strict=True)


class CreateSession(_Body):
    model: str = Field(description="<task>-<arch>, optionally @<version>.", examples=["key-csc"])
    version: int | None = Field(
        default=None, ge=1, description="Pin a version (default: the latest)."
    )
    record: bool = Field(
        default=False, description="Keep the observations, to label the episode later."
    )


class SessionCreated(BaseModel):
    session_id: str
    model: str
    version: int
    hidden: list[float] = Field(description="h0, the learnt initial hidden state (H,).")
    cell: list[float] = Field(description="c0, the learnt initial LSTM cell state (H,).")
    t: int = Field(description="The next step index: 0.")
    expires_at: str = Field(description="RFC 3339 UTC; every request pushes it back.")
    record: bool = False


class StepRequest(_Body):
    t: int = Field(ge=0, description="Step index of the first observation.")
    observations: list[Observation] = Field(description="One or more consecutive states (n, D).")


class StepResponse(BaseModel):
    """The answer of a session on a single model (an ensemble's adds ``reward_std``:
    :class:`EnsembleStepResponse`)."""

    rewards: list[float] = Field(description="One reward per observation (n,).")
    hidden: list[list[float]] = Field(description="h after each step (n, H).")
    cell: list[float] = Field(
        description=(
            "c, the LSTM cell state after the last step (H,). With h it is the model's whole "
            "recurrent state: the reward of the next step is a function of (s, h, c)."
        )
    )
    t: int = Field(description="The next step index: the request's t + n.")


class EnsembleStepResponse(StepResponse):
    """The answer of a session on an ensemble checkpoint (served as ``<task>-ens-<arch>``,
    ``members`` K in ``GET /v1/models``): ``StepResponse`` and ``reward_std``. A single
    model's answer has no ``reward_std`` (absent, not null)."""

    reward_std: list[float] = Field(
        description=(
            "The members' sample std (ddof 1; 0 for one member) of each reward (n,): the "
            "spread around `rewards`, which are the members' mean."
        ),
    )


class VectorItem(_Body):
    session_id: str
    t: int = Field(ge=0)
    observation: Observation


class VectorStepRequest(_Body):
    items: list[VectorItem]


class VectorItemResult(BaseModel):
    session_id: str
    reward: float | None = None
    hidden: list[float] | None = None
    cell: list[float] | None = None
    t: int | None = None
    reward_std: float | None = Field(
        default=None,
        description=(
            "A session on an ensemble only (absent for a single model and for a failed item): "
            "the members' std of this reward."
        ),
    )
    error: dict[str, Any] | None = Field(
        default=None, description="A problem object, if this item failed."
    )


class VectorStepResponse(BaseModel):
    items: list[VectorItemResult]
    errors: int = Field(description="How many items failed.")


class SessionSummary(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    session_id: str
    model: str
    version: int
    steps: int
    return_: float = Field(alias="return", description="Predicted return: Σ rewards streamed.")
    hidden: list[float]
    cell: list[float]


class SessionInfo(SessionSummary):
    t: int
    created_at: str
    expires_at: str
    record: bool


class RewardsRequest(_Body):
    model: str = Field(examples=["key-csc"])
    version: int | None = Field(default=None, ge=1)
    trajectories: list[list[Observation]] = Field(description="Whole trajectories (T_i, D).")


class RewardsResponse(BaseModel):
    model: str
    version: int
    rewards: list[list[float]]
    returns: list[float]
    hidden: list[list[list[float]]]
    reward_std: list[list[float]] | None = Field(
        default=None,
        description=(
            "An ensemble only (absent for a single model): per trajectory, the members' std "
            "(ddof 1; 0 for one member) of each reward (T_i,)."
        ),
    )
    return_std: list[float] | None = Field(
        default=None,
        description=(
            "An ensemble only (absent for a single model): per trajectory, the members' std of "
            "its predicted return."
        ),
    )


class ModelSummary(BaseModel):
    name: str
    task: str
    arch: str
    latest: int
    versions: list[int]
    obs_dim: int
    obs_names: list[str]
    hidden_size: int
    members: int = Field(
        description=(
            "K, the members of an ensemble checkpoint (whose answers carry `reward_std`, and "
            "`return_std` in /v1/rewards), or 1 for a single model."
        )
    )
    metrics: dict[str, Any]


class ModelList(BaseModel):
    models: list[ModelSummary]
    directory: str


class ModelDetail(BaseModel):
    name: str
    latest: int
    versions: list[dict[str, Any]] = Field(
        description=(
            "Each version's details: version, task, arch, preset, obs_dim, obs_names, "
            "hidden_size, members (K for an ensemble, 1 for a single model), h0, c0, "
            "label_scale, normaliser, parameters, metrics, seed, created_at, content_hash."
        )
    )


class ReloadReport(BaseModel):
    added: list[str]
    retired: list[str]
    errors: dict[str, str]
    models: int
    versions: int


class Problem(BaseModel):
    """RFC 9457 problem details (``application/problem+json``)."""

    model_config = ConfigDict(extra="allow")

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None


class EpisodeBatchAnswer(BaseModel):
    items: list[EpisodeInfo | Problem] = Field(
        description="Per item, in request order: its answer, or its problem."
    )
    errors: int = Field(description="How many items are problems.")


class LabelBatchAnswer(BaseModel):
    items: list[LabelInfo | TaskLabelInfo | Problem] = Field(
        description="Per item, in request order: its answer, or its problem."
    )
    errors: int = Field(description="How many items are problems.")


class PreferenceBatchAnswer(BaseModel):
    items: list[PreferenceInfo | Problem] = Field(
        description="Per item, in request order: its answer, or its problem."
    )
    errors: int = Field(description="How many items are problems.")


class RatingBatchAnswer(BaseModel):
    items: list[RatingInfo | Problem] = Field(
        description="Per item, in request order: its answer, or its problem."
    )
    errors: int = Field(description="How many items are problems.")
