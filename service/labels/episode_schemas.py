"""Request and response bodies of ``POST /v1/episodes`` (pydantic; docs/guide/service.md)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field, RootModel

from spectator.service.labels.label_schemas import (
    EPISODE_ID_DOC,
    EPISODE_ID_PATTERN,
    SOURCE_PATTERN,
    StrictBody,
    batch_items,
)
from spectator.service.labels.task_schemas import TASK_NAME_PATTERN

__all__ = ["EpisodeBatchRequest", "EpisodeInfo", "EpisodeRequest", "EpisodeSubmission"]


class EpisodeRequest(StrictBody):
    task: str = Field(
        pattern=TASK_NAME_PATTERN, description="A built-in or user task.", examples=["key"]
    )
    observations: list[list[float]] = Field(description="The whole trajectory (T, D).")
    episode_id: str | None = Field(
        default=None, pattern=EPISODE_ID_PATTERN, description=EPISODE_ID_DOC
    )
    source: str = Field(
        default="api",
        pattern=SOURCE_PATTERN,
        description="Where it came from (a policy, an import…): 1-64 of letters, digits, '_.:-'.",
    )


class EpisodeBatchRequest(StrictBody):
    episodes: list[dict[str, Any]] = batch_items(
        "Episodes, each as the single form (EpisodeRequest)"
    )


class EpisodeSubmission(RootModel[EpisodeRequest | EpisodeBatchRequest]):
    """``POST /v1/episodes``: one episode, or a batch of them."""


class EpisodeInfo(BaseModel):
    episode_id: str
    task: str
    steps: int
    source: str
    created_at: str = Field(description="When it was first stored (RFC 3339 UTC).")
    duplicate: bool = Field(
        default=False, description="True when this request repeated a stored episode (200)."
    )
