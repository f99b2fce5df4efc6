"""Request and response bodies of ``/v1/tasks`` (pydantic; docs/guide/service.md)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "TASK_NAME_PATTERN",
    "TaskInfo",
    "TaskLabelCounts",
    "TaskLabelSources",
    "TaskList",
    "TaskRequest",
]

TASK_NAME_PATTERN = r"^[a-z][a-z0-9_]{0,63}$"
MAX_OBS_DIM = 4096


class TaskRequest(BaseModel):
    # strict: JSON true is not the number 1, nor 0 the boolean false, as the schema says.
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(
        pattern=TASK_NAME_PATTERN,
        description="1-64 of lower-case letters, digits and '_', starting with a letter; "
        "the first half of its models' names (<task>-<arch>).",
        examples=["cart"],
    )
    obs_dim: int = Field(ge=1, le=MAX_OBS_DIM, description="D, the length of one observation.")
    obs_names: list[str] | None = Field(
        default=None,
        max_length=MAX_OBS_DIM,
        description="One distinct, non-empty name per feature (obs_dim of them).",
    )
    description: str | None = Field(default=None, max_length=2000)

    @model_validator(mode="after")
    def _names_fit(self) -> TaskRequest:
        names = self.obs_names
        if names is None:
            return self
        if len(names) != self.obs_dim:
            raise ValueError(f"obs_names has {len(names)} names for obs_dim {self.obs_dim}")
        if any(not n for n in names):
            raise ValueError("obs_names holds an empty name")
        if len(set(names)) != len(names):
            raise ValueError("obs_names holds the same name twice")
        return self


class TaskLabelCounts(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    return_: int = Field(
        alias="return",
        description="Return labels: of stored episodes, and model-form labels of its models.",
    )
    preference: int = Field(description="Pairwise preferences between its stored episodes.")
    rating: int = Field(description="Ratings of its stored episodes (one per episode).")


class TaskLabelSources(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    return_: dict[str, int] = Field(alias="return", description="Return labels per source.")
    preference: dict[str, int] = Field(description="Preferences per source.")
    rating: dict[str, int] = Field(description="Ratings per source.")


class TaskInfo(BaseModel):
    model_config = ConfigDict(populate_by_name=True)

    name: str
    obs_dim: int
    obs_names: list[str] | None
    description: str | None
    builtin: bool = Field(description="One of the library's tasks (never stored).")
    episodes: int = Field(description="Stored episodes of the task, labelled or not.")
    labels: TaskLabelCounts = Field(description="Labels by kind.")
    by_source: TaskLabelSources = Field(description="Labels by kind and source.")
    scale: list[str] = Field(
        description="The rating scale, worst first (bad, neutral, good unless set: "
        "PUT /v1/tasks/{name}/scale)."
    )
    ratings: dict[str, int] = Field(description="Ratings per level of the scale, in its order.")
    models: list[str] = Field(description="Served models of the task (<task>-<arch>).")


class TaskList(BaseModel):
    tasks: list[TaskInfo] = Field(description="Built-in tasks first, then user tasks by name.")
