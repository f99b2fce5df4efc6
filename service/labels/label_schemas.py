"""Request and response bodies of the label endpoints (pydantic; docs/guide/service.md).

``return`` is a Python keyword, so the field is ``return_`` with the JSON name ``return``.
Observations are checked against the model (length, finiteness in float32) by
:class:`spectator.service.labels.label_intake.LabelService`, which knows what the model observes.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, RootModel, field_validator

from spectator.service.labels.task_schemas import TASK_NAME_PATTERN

__all__ = [
    "EPISODE_ID_DOC",
    "EPISODE_ID_PATTERN",
    "MAX_BATCH",
    "SOURCE_DOC",
    "SOURCE_PATTERN",
    "EpisodeLabelRequest",
    "LabelBatchRequest",
    "LabelInfo",
    "LabelRequest",
    "LabelStats",
    "LabelSubmission",
    "ModelLabelStats",
    "SessionLabelRequest",
    "StrictBody",
    "TaskLabelInfo",
    "TaskLabelRequest",
    "batch_items",
]

EPISODE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,127}$"
SOURCE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,63}$"

#: Items in one batch (``POST /v1/labels {"labels": […]}``, ``POST /v1/episodes``).
MAX_BATCH = 1000

EPISODE_ID_DOC = _EPISODE_ID = (
    "Idempotency key (1-128 of letters, digits, '_', '.', ':', '-'): a retry with the same "
    "id and content is stored once; the same id with other content is a 409. Omitted: the "
    "server makes one up, and a resent request would be stored again."
)
SOURCE_DOC = _SOURCE = "Who labelled it (oracle, rater, survey…): 1-64 of letters, digits, '_.:-'."


def batch_items(what: str) -> Any:
    """The field of a batch's items (1 to :data:`MAX_BATCH` JSON objects); ``what``: the items
    and their single form, as "Episodes, each as the single form (EpisodeRequest)"."""
    return Field(
        min_length=1,
        max_length=MAX_BATCH,
        description=f"{what}, checked and stored one by one: a bad item is answered by its "
        "problem and stores nothing, the others are stored.",
    )


class StrictBody(BaseModel):
    """A request body: strict JSON types, no unknown members, ``episode_id`` not 'stats'."""

    # strict: JSON true is not the number 1, nor 0 the boolean false, as the schema says.
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    @field_validator("episode_id", check_fields=False)
    @classmethod
    def _not_reserved(cls, value: str | None) -> str | None:
        if value == "stats":
            raise ValueError("'stats' is reserved (GET /v1/labels/stats): choose another id")
        return value


class LabelRequest(StrictBody):
    model: str = Field(description="<task>-<arch>, optionally @<version>.", examples=["key-csc"])
    version: int | None = Field(
        default=None, ge=1, description="Check against this version (default: the latest)."
    )
    observations: list[list[float]] = Field(description="The whole trajectory (T, D).")
    return_: float = Field(alias="return", description="The trajectory's return (task units).")
    episode_id: str | None = Field(
        default=None, pattern=EPISODE_ID_PATTERN, description=_EPISODE_ID
    )
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=_SOURCE)


class SessionLabelRequest(StrictBody):
    return_: float = Field(alias="return", description="The episode's return (task units).")
    episode_id: str | None = Field(
        default=None,
        pattern=EPISODE_ID_PATTERN,
        description="Default: session-<session id>, so a retried call is stored once.",
    )
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=_SOURCE)


class TaskLabelRequest(StrictBody):
    task: str = Field(
        pattern=TASK_NAME_PATTERN, description="A built-in or user task.", examples=["key"]
    )
    observations: list[list[float]] = Field(description="The whole trajectory (T, D).")
    return_: float = Field(alias="return", description="The trajectory's return (task units).")
    episode_id: str | None = Field(
        default=None, pattern=EPISODE_ID_PATTERN, description=_EPISODE_ID
    )
    source: str = Field(
        default="api", pattern=SOURCE_PATTERN, description=_SOURCE + " The episode's too."
    )


class EpisodeLabelRequest(StrictBody):
    episode_id: str = Field(
        pattern=EPISODE_ID_PATTERN,
        description="A stored episode (POST /v1/episodes, or a recorded session: its id).",
    )
    return_: float = Field(alias="return", description="The episode's return (task units).")
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=_SOURCE)


class LabelBatchRequest(StrictBody):
    labels: list[dict[str, Any]] = batch_items(
        "Labels, each in one of the single forms (LabelRequest, TaskLabelRequest, "
        "EpisodeLabelRequest)"
    )


class LabelSubmission(
    RootModel[LabelRequest | TaskLabelRequest | EpisodeLabelRequest | LabelBatchRequest]
):
    """``POST /v1/labels``: the model, task or episode form, or a batch of them."""


class LabelInfo(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    label_id: int
    episode_id: str
    model: str
    version: int = Field(description="The model version whose observation spec it passed.")
    source: str
    steps: int
    return_: float = Field(alias="return")
    session_id: str | None = None
    created_at: str = Field(description="When it was first stored (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when this request repeated a stored label (200)."
    )


class ModelLabelStats(BaseModel):
    labels: int
    steps: int
    sources: dict[str, int] = Field(description="Labels per source.")


class TaskLabelCounts(BaseModel):
    episodes: int = Field(description="Stored episodes of the task (labelled or not).")
    labels: dict[str, int] = Field(
        description="The task's labels by kind (return, preference, rating), returns in either "
        "form each once, as GET /v1/tasks/{name} counts them."
    )


class LabelStats(BaseModel):
    total: int = Field(description="Model-form labels (POST /v1/labels with model).")
    models: dict[str, ModelLabelStats]
    tasks: dict[str, TaskLabelCounts] = Field(
        default_factory=dict,
        description="Per task: its episodes and labels by kind (returns of the task and "
        "episode forms too, preferences, ratings).",
    )
    store: str = Field(description="sqlite or postgresql.")


class TaskLabelInfo(BaseModel):
    """A stored return label of a stored episode (the task and episode forms)."""

    model_config = ConfigDict(populate_by_name=True)

    episode_id: str
    task: str
    return_: float = Field(alias="return")
    source: str = Field(description="Who labelled it.")
    steps: int
    created_at: str = Field(description="When the label was first stored (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when this request repeated a stored label (200)."
    )
