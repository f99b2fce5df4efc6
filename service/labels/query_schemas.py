"""The answer of ``GET /v1/queries`` (pydantic, for the OpenAPI document; docs/guide/service.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

__all__ = ["EpisodeProposal", "PairProposal", "QueryAnswer", "QueryKind", "QueryStrategy"]

QueryKind = Literal["return", "preference", "rating"]
QueryStrategy = Literal["disagreement", "hedged", "random"]


class EpisodeProposal(BaseModel):
    episode_id: str = Field(description="A stored episode without a label of the kind asked.")
    score: float | None = Field(
        description="The members' std of its predicted return; null for strategy=random."
    )


class PairProposal(BaseModel):
    a: str = Field(description="A stored episode of the task.")
    b: str = Field(description="Another, never compared with a.")
    score: float | None = Field(
        description="The members' std of the probability that a ≻ b; null for strategy=random."
    )


class QueryAnswer(BaseModel):
    task: str
    kind: QueryKind
    strategy: QueryStrategy
    model: str | None = Field(description="The ensemble that scored them; null for random.")
    version: int | None = Field(description="Its version; null for random.")
    seed: int = Field(
        description="The seed of the draws (yours; else 0 for disagreement and hedged, a fresh "
        "one for random): the same seed on the same store and model gives the same answer."
    )
    candidates: int = Field(description="Episodes (pairs, for preferences) considered.")
    unlabelled: int = Field(
        description="Episodes without a label of the kind (pairs not yet compared)."
    )
    items: list[EpisodeProposal] | list[PairProposal] = Field(
        description="At most n proposals, the most worth labelling first."
    )
