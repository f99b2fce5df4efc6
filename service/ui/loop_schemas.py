"""The answers of ``GET /v1/loops`` and ``GET /v1/loops/{name}``, for the OpenAPI document
(the routes answer the dicts :mod:`.loops` builds; tests/ui/test_loops_api.py checks them
against these models)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

__all__ = [
    "EpisodeSeries",
    "LabelRound",
    "LoopInfo",
    "LoopList",
    "LoopResume",
    "LoopRetrain",
    "LoopSeries",
    "LoopVersion",
]


class LoopInfo(BaseModel):
    name: str = Field(description="The loop's id (its loop_id, else its folder's name), unique.")
    directory: str = Field(description="The loop's folder on the server.")
    status: Literal["not started", "running", "finished"] = Field(
        description="finished: its last start or resume was followed by a done event."
    )
    task: str | None
    kind: str | None = Field(description="What is asked: return, preference or rating.")
    labeller: str | None = Field(description="oracle, callback or people.")
    model: str | None = Field(description="The served model it trains (<task>-<arch>).")
    algo: str | None = Field(description="The agent's algorithm (dqn, sac, ppo).")
    budget: int | None = Field(description="Most labels asked.")
    labels: int = Field(description="Labels used so far.")
    env_steps: int = Field(description="Environment steps reached.")
    env_steps_target: int | None = Field(description="Environment steps it runs to.")
    episodes: int = Field(description="Finished episodes (lines of episodes.jsonl).")
    versions: list[int] = Field(description="Versions published or adopted, in order.")
    mean_env_return: float | None = Field(
        description="The true return over the last 20 episodes at the last labelling round."
    )
    started_at: str | None
    updated_at: str | None = Field(description="When the loop last wrote one of its files.")
    idle_s: float | None = Field(description="Seconds since then, by the server's clock.")


class LoopList(BaseModel):
    loops: list[LoopInfo] = Field(description="In the order spectator serve --loop named them.")


class LabelRound(BaseModel):
    env_steps: int
    labels: int = Field(description="Labels used by the end of the round.")
    time: float | None = Field(description="Unix seconds.")
    episodes: int | None
    version: int | None = Field(description="The version new episodes were served by.")
    mean_env_return: float | None
    asked: int | None
    answered: int | None
    declined: int | None
    sent: int | None


class LoopVersion(BaseModel):
    version: int
    labels: int | None = Field(description="Labels used when it was adopted.")
    at_env_steps: int | None
    gate: dict[str, Any] | None = Field(
        description="The gate's figures (metric, bags, current, candidate, threshold, …)."
    )
    seconds: float | None = Field(description="Its retrain's seconds.")
    time: float | None
    relabel: dict[str, Any] | None = Field(
        description="The replay buffer rescored (or measured) when it landed."
    )


class LoopRetrain(BaseModel):
    env_steps: int
    labels: int | None
    status: str | None = Field(description="published, refused, waiting or failed.")
    version: int | None
    gate: dict[str, Any] | None
    message: str | None
    seconds: float | None
    time: float | None


class LoopResume(BaseModel):
    env_steps: int
    time: float | None


class EpisodeSeries(BaseModel):
    total: int = Field(description="Finished episodes.")
    every: int = Field(description="Every how many episodes a point is (1 up to 2,000).")
    mean_over: int = Field(description="Episodes in the trailing moving means.")
    env_steps: list[int] = Field(description="The agent's steps when each episode ended.")
    env_return: list[float | None] = Field(description="The true return (null without one).")
    served_return: list[float | None] = Field(description="The served model's return.")
    version: list[int | None] = Field(description="The version that served the episode.")
    env_return_mean: list[float | None]
    served_return_mean: list[float | None]


class LoopSeries(BaseModel):
    loop: LoopInfo
    config: dict[str, Any] = Field(description="The configuration it runs with.")
    labels: list[LabelRound] = Field(description="Each labelling round (at most 2,000).")
    versions: list[LoopVersion]
    retrains: list[LoopRetrain]
    resumes: list[LoopResume]
    episodes: EpisodeSeries
    done: dict[str, Any] | None = Field(description="The done event, once finished.")
