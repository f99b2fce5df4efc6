"""The service's configuration: :class:`Settings`, read once from ``SPECTATOR_*`` variables.

``create_app(settings)`` takes a :class:`Settings`; nothing reads the environment after
that, so tests build apps with different settings side by side. Every default is the safe
choice: bind 127.0.0.1, bounded sessions, bodies and batch sizes.

Example:
    >>> Settings(session_ttl_s=60, max_sessions=10).session_ttl_s
    60.0
"""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from spectator.labelstore.engine import DEFAULT_URL

__all__ = ["DEFAULT_LABEL_STORE", "DEFAULT_MODELS_DIR", "Settings"]


def _shipped_checkpoints() -> Path:
    # find_spec locates the package without importing it (and torch with it), which keeps
    # `spectator serve`'s supervisor process light.
    # By its full name: a bare "models" would find a folder of that name in the working
    # directory (a user's own, or nothing outside the repository).
    spec = importlib.util.find_spec("spectator.models")
    if spec is None or spec.origin is None:
        return Path("models/checkpoints")
    return Path(spec.origin).resolve().parent / "checkpoints"


DEFAULT_MODELS_DIR = _shipped_checkpoints()
#: Relative to the server's working directory, beside the datasets (``data/<task>.npz``);
#: ``spectator labels`` and ``spectator retrain`` default to the same file.
DEFAULT_LABEL_STORE = DEFAULT_URL
_LABEL_URL = ("sqlite://", "postgresql://", "postgresql+psycopg://", "postgres://")
_PREFIX = re.compile(r"[A-Za-z0-9_:.\-{}]{1,64}")


class Settings(BaseSettings):
    """Everything the server can be told; each field is ``SPECTATOR_<FIELD>`` in upper case."""

    model_config = SettingsConfigDict(env_prefix="SPECTATOR_", extra="ignore", frozen=True)

    # -- where and how to serve --------------------------------------------------------------
    models_dir: Path = Field(
        default=DEFAULT_MODELS_DIR,
        description="Directory searched recursively for *.safetensors checkpoints.",
    )
    host: str = Field(default="127.0.0.1", description="Bind address (spectator serve).")
    port: int = Field(default=8000, ge=0, le=65535, description="Port (spectator serve).")
    workers: int = Field(default=1, ge=1, le=64, description="uvicorn worker processes.")
    poll_interval_s: float = Field(
        default=30.0, ge=0, description="Seconds between scans for new checkpoints; 0 turns it off."
    )
    torch_threads: int = Field(default=1, ge=1, description="torch intra-op threads (tiny models).")
    access_log: bool = Field(
        default=False, description="uvicorn's per-request log (INFO per step)."
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "info"

    # -- sessions ------------------------------------------------------------------------------
    session_store: str = Field(
        default="memory", description="'memory' or a Redis URL (redis://, rediss://, unix://)."
    )
    redis_prefix: str = Field(default="spectator:", description="Prefix of every Redis key.")
    redis_max_connections: int = Field(
        default=64,
        ge=1,
        le=10_000,
        description="Redis connections per worker; requests beyond them wait (up to 5 s) for one.",
    )
    session_ttl_s: float = Field(
        default=600.0, gt=0, description="Idle time before a session expires."
    )
    expired_memory_s: float = Field(
        default=3600.0,
        ge=0,
        description="How long an expired session is remembered, so it answers 410, not 404.",
    )
    max_sessions: int = Field(default=100_000, ge=1, description="Open sessions before 429.")
    max_session_bytes: int = Field(
        default=1 << 30,
        ge=4096,
        description=(
            "Bytes the sessions of one store may hold (records, stored answers, recorded "
            "observations; session_record.footprint) before creates and steps answer 429."
        ),
    )

    # -- labels --------------------------------------------------------------------------------
    label_store: str = Field(
        default=DEFAULT_LABEL_STORE,
        description="Label store URL: sqlite:///path.sqlite or postgresql://user@host/db.",
    )
    max_label_steps: int = Field(
        default=2048,
        ge=1,
        le=1_000_000,
        description="Longest labelled trajectory, and the most steps a record: true session keeps.",
    )
    query_candidates: int = Field(
        default=2000,
        ge=2,
        le=100_000,
        description=(
            "Most stored episodes one GET /v1/queries scores (the most recent; also at most "
            "max_scored_steps steps in all): its work is K forwards of these episodes."
        ),
    )

    # -- the page --------------------------------------------------------------------------------
    loops: Annotated[list[Path], NoDecode] = Field(
        default_factory=list,
        description=(
            "Folders of online loops (spectator loop --dir) that GET /v1/loops and the page's "
            "loop view show, separated by the OS's path separator (':'), as in PATH."
        ),
    )

    # -- request limits ------------------------------------------------------------------------
    max_body_bytes: int = Field(
        default=1024 * 1024, ge=1024, description="Largest request body (413)."
    )
    large_body_bytes: int = Field(
        default=64 * 1024,
        ge=0,
        description=(
            "Bodies larger than this are parsed, checked, scored and answered in a worker "
            "thread, so that the event loop keeps answering small requests meanwhile."
        ),
    )
    max_steps_per_request: int = Field(
        default=1024, ge=1, description="Observations per steps call."
    )
    max_items_per_request: int = Field(default=1024, ge=1, description="Items per POST /v1/steps.")
    max_trajectories: int = Field(
        default=1024, ge=1, description="Trajectories per POST /v1/rewards."
    )
    max_scored_steps: int = Field(
        default=262_144,
        ge=1,
        description="Total steps over all trajectories of one /v1/rewards call.",
    )
    header_timeout_s: float = Field(
        default=10.0,
        gt=0,
        le=3600,
        description=(
            "Seconds a connection may take to send a request's line and headers (from its "
            "opening, or a later request's first byte) before it is closed (spectator serve)."
        ),
    )

    # -- micro-batching ------------------------------------------------------------------------
    microbatch: bool = Field(
        default=False,
        description=(
            "Gather concurrent single-step requests on one model version into one model call "
            "(off by default: see docs/benchmarks.md)."
        ),
    )
    microbatch_window_ms: float = Field(
        default=0.0,
        ge=0,
        le=50,
        description="Extra wait for a batch to fill; 0 = one event-loop turn.",
    )
    microbatch_max: int = Field(default=256, ge=1, description="Largest micro-batch.")

    # -- security ------------------------------------------------------------------------------
    api_tokens: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list,
        description="Comma-separated bearer tokens; when set, admin calls need one.",
    )
    auth_scope: Literal["admin", "all"] = Field(
        default="admin",
        description="Which calls need a token when tokens are set: admin only, or all.",
    )

    @field_validator("api_tokens", mode="before")
    @classmethod
    def _split_tokens(cls, value: object) -> object:
        if isinstance(value, str):
            return [t.strip() for t in value.split(",") if t.strip()]
        return value

    @field_validator("api_tokens")
    @classmethod
    def _long_enough(cls, value: list[SecretStr]) -> list[SecretStr]:
        for token in value:
            if len(token.get_secret_value()) < 16:
                raise ValueError("every API token needs at least 16 characters")
        return value

    @field_validator("loops", mode="before")
    @classmethod
    def _split_loops(cls, value: object) -> object:
        if isinstance(value, str):
            return [p.strip() for p in value.split(os.pathsep) if p.strip()]
        return value

    @field_validator("session_store")
    @classmethod
    def _known_store(cls, value: str) -> str:
        if value != "memory" and not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError(
                f"session_store must be 'memory' or a Redis URL (redis://host:6379/0), got "
                f"{value!r}"
            )
        return value

    @field_validator("label_store")
    @classmethod
    def _known_label_store(cls, value: str) -> str:
        if not value.startswith(_LABEL_URL):
            raise ValueError(
                "label_store must be an SQLite or PostgreSQL URL (sqlite:///data/labels.sqlite, "
                f"postgresql://user@host:5432/db), got {value!r}"
            )
        return value

    @field_validator("redis_prefix")
    @classmethod
    def _safe_prefix(cls, value: str) -> str:
        if not _PREFIX.fullmatch(value):
            raise ValueError("redis_prefix: 1-64 characters of letters, digits and _:.-{}")
        return value

    @property
    def uses_redis(self) -> bool:
        return self.session_store != "memory"

    def redacted_store(self) -> str:
        """The store URL without its password, for logs."""
        return re.sub(r"//[^@/]*@", "//***@", self.session_store)

    def redacted_label_store(self) -> str:
        """The label store URL without its password, for logs."""
        return re.sub(r"//([^:@/]*):[^@/]*@", r"//\1:***@", self.label_store)
