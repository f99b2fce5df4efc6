"""Request and response bodies of the label endpoints (pydantic; docs/guide/service.md).

``return`` is a Python keyword, so the field is ``return_`` with the JSON name ``return``.
Observations are checked against the model (length, finiteness in float32) by
:class:`spectator.service.labels.label_intake.LabelService`, which knows what the model observes.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = [
    "EPISODE_ID_PATTERN",
    "SOURCE_PATTERN",
    "LabelInfo",
    "LabelRequest",
    "LabelStats",
    "ModelLabelStats",
    "SessionLabelRequest",
]

EPISODE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,127}$"
SOURCE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,63}$"

_EPISODE_ID = (
    "Idempotency key (1-128 of letters, digits, '_', '.', ':', '-'): a retry with the same "
    "id and content is stored once; the same id with other content is a 409. Omitted: the "
    "server makes one up, and a resent request would be stored again."
)
_SOURCE = "Who labelled it (oracle, rater, survey…): 1-64 of letters, digits, '_.:-'."


class _Body(BaseModel):
    # strict: JSON true is not the number 1, nor 0 the boolean false, as the schema says.
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    @field_validator("episode_id", check_fields=False)
    @classmethod
    def _not_reserved(cls, value: str | None) -> str | None:
        if value == "stats":
            raise ValueError("'stats' is reserved (GET /v1/labels/stats): choose another id")
        return value


class LabelRequest(_Body):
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


class SessionLabelRequest(_Body):
    return_: float = Field(alias="return", description="The episode's return (task units).")
    episode_id: str | None = Field(
        default=None,
        pattern=EPISODE_ID_PATTERN,
        description="Default: session-<session id>, so a retried call is stored once.",
    )
    source: str = Field(default="api", pattern=SOURCE_PATTERN, description=_SOURCE)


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


class LabelStats(BaseModel):
    total: int
    models: dict[str, ModelLabelStats]
    store: str = Field(description="sqlite or postgresql.")
