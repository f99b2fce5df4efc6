"""Request and response bodies of ``POST /v1/preferences``, ``POST /v1/ratings`` and
``PUT /v1/tasks/{name}/scale`` (pydantic; docs/guide/service.md)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, RootModel, field_validator, model_validator

from spectator.service.labels.label_schemas import (
    EPISODE_ID_DOC,
    EPISODE_ID_PATTERN,
    SOURCE_DOC,
    SOURCE_PATTERN,
    StrictBody,
    batch_items,
)
from spectator.service.labels.task_schemas import TASK_NAME_PATTERN

__all__ = [
    "MAX_LEVELS",
    "PreferenceBatchRequest",
    "PreferenceInfo",
    "PreferenceRequest",
    "PreferenceSubmission",
    "RatingBatchRequest",
    "RatingInfo",
    "RatingRequest",
    "RatingSubmission",
    "ScaleInfo",
    "ScaleRequest",
]

#: Most levels of a rating scale.
MAX_LEVELS = 64

EpisodeId = Annotated[str, Field(pattern=EPISODE_ID_PATTERN)]
Observations = list[list[float]]

_EPISODE = (
    "A stored episode of the task (its episode_id), or the episode itself (its observations, "
    "T × D), stored with the preference under the id obs-<32 hex digits of its digest>, so a "
    "retry stores it once."
)


class PreferenceRequest(StrictBody):
    task: str = Field(
        pattern=TASK_NAME_PATTERN, description="The task of both episodes.", examples=["key"]
    )
    a: EpisodeId | Observations = Field(description=_EPISODE)
    b: EpisodeId | Observations = Field(description=_EPISODE + " Never the same as a.")
    preferred: Literal["a", "b", "tie"] = Field(
        description="'a': a is better than b; 'b': b is better than a; 'tie': neither."
    )
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=SOURCE_DOC)
    preference_id: str | None = Field(
        default=None, pattern=EPISODE_ID_PATTERN, description=EPISODE_ID_DOC
    )


class PreferenceBatchRequest(StrictBody):
    preferences: list[dict[str, Any]] = batch_items(
        "Preferences, each as the single form (PreferenceRequest)"
    )


class PreferenceSubmission(RootModel[PreferenceRequest | PreferenceBatchRequest]):
    """``POST /v1/preferences``: one preference, or a batch of them."""


class RatingRequest(StrictBody):
    task: str = Field(
        pattern=TASK_NAME_PATTERN, description="The episode's task.", examples=["key"]
    )
    episode_id: str | None = Field(
        default=None,
        pattern=EPISODE_ID_PATTERN,
        description="A stored episode of the task; with observations, the id to store them "
        "under (" + EPISODE_ID_DOC + ")",
    )
    observations: Observations | None = Field(
        default=None,
        description="The episode itself (T × D), stored with the rating: under episode_id, "
        "or under obs-<32 hex digits of its digest>, so a retry stores it once.",
    )
    rating: Annotated[str, Field(min_length=1, max_length=64)] | int = Field(
        description="A level of the task's scale, by name ('good') or index (0 = worst)."
    )
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=SOURCE_DOC)

    @model_validator(mode="after")
    def _an_episode(self) -> RatingRequest:
        if self.episode_id is None and self.observations is None:
            raise ValueError("a rating needs its episode: episode_id or observations")
        return self


class RatingBatchRequest(StrictBody):
    ratings: list[dict[str, Any]] = batch_items("Ratings, each as the single form (RatingRequest)")


class RatingSubmission(RootModel[RatingRequest | RatingBatchRequest]):
    """``POST /v1/ratings``: one rating, or a batch of them."""


class ScaleRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    scale: list[Annotated[str, Field(min_length=1, max_length=64)]] = Field(
        min_length=2,
        max_length=MAX_LEVELS,
        description="The levels, worst first: 2 to 64 distinct names of 1-64 characters.",
        examples=[["bad", "neutral", "good"]],
    )

    @field_validator("scale")
    @classmethod
    def _distinct(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError("scale holds the same level twice")
        return value


class PreferenceInfo(BaseModel):
    preference_id: str
    task: str
    a: str = Field(description="Episode a's id (made from its digest when sent inline).")
    b: str = Field(description="Episode b's id.")
    preferred: Literal["a", "b", "tie"]
    source: str
    created_at: str = Field(description="When it was first stored (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when this request repeated a stored preference (200)."
    )


class RatingInfo(BaseModel):
    episode_id: str = Field(description="The rated episode (made from its digest when inline).")
    task: str
    rating: str = Field(description="The level's name.")
    index: int = Field(description="The level's index in the task's scale, 0 = worst.")
    source: str
    steps: int = Field(description="The episode's length.")
    created_at: str = Field(description="When the rating was first stored (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when this request repeated a stored rating (200)."
    )


class ScaleInfo(BaseModel):
    task: str
    scale: list[str] = Field(description="The levels, worst first.")
    created_at: str = Field(description="When it was set (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when the same scale was set already (200)."
    )
