"""Errors as RFC 9457 problem details: :class:`ProblemError` and the catalogue of types.

Every error the service returns is ``application/problem+json``::

    {"type": "urn:spectator:problem:session-expired", "title": "Session expired",
     "status": 410, "detail": "session … was idle for more than 600 s …", "instance": "/v1/…"}

``type`` is a stable identifier clients can branch on (the client maps it onto its
exception tree); ``detail`` says what to do. Extra members (``expected_t``, ``errors``…)
carry what a program needs to recover. The catalogue :data:`PROBLEMS` lists every type with
its status and title; docs/guide/service.md renders the same table.
:func:`problem_from_errors` renders pydantic's validation errors as a problem (a whole body's,
or one item's of a batch).

Exceptions:

    ProblemError                       an error with a problem body (raised anywhere)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = [
    "PROBLEMS",
    "PROBLEM_MEDIA_TYPE",
    "TYPE_PREFIX",
    "ProblemError",
    "problem_body",
    "problem_from_errors",
]

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_PREFIX = "urn:spectator:problem:"

#: slug → (status, title)
PROBLEMS: dict[str, tuple[int, str]] = {
    "malformed-json": (400, "Request body is not valid JSON"),
    "unauthorized": (401, "Missing or wrong bearer token"),
    "not-found": (404, "No such endpoint"),
    "model-not-found": (404, "Unknown model"),
    "model-version-not-found": (404, "Unknown model version"),
    "session-not-found": (404, "Unknown session"),
    "label-not-found": (404, "Unknown label"),
    "task-not-found": (404, "Unknown task"),
    "episode-not-found": (404, "Unknown episode"),
    "loop-not-found": (404, "Unknown loop"),
    "method-not-allowed": (405, "Method not allowed"),
    "step-out-of-order": (409, "Step index out of order"),
    "step-conflict": (409, "Step already taken with other observations"),
    "session-busy": (409, "Session changed during the request"),
    "label-conflict": (409, "Episode already labelled with other content"),
    "session-not-recorded": (409, "Session was not recorded"),
    "task-conflict": (409, "Task name taken by another spec"),
    "episode-conflict": (409, "Episode already stored with other content"),
    "preference-conflict": (409, "Preference already stored with other content"),
    "rating-conflict": (409, "Episode already rated otherwise"),
    "scale-conflict": (409, "Task's rating scale set to other levels"),
    "no-ensemble": (409, "No ensemble served for the task"),
    "session-expired": (410, "Session expired"),
    "model-version-retired": (410, "Model version no longer served"),
    "body-too-large": (413, "Request body too large"),
    "unsupported-media-type": (415, "Request body must be JSON"),
    "invalid-request": (422, "Request does not match the schema"),
    "invalid-model-name": (422, "Invalid model name"),
    "observation-length": (422, "Wrong observation length"),
    "observation-not-finite": (422, "Observation is not finite"),
    "observation-out-of-range": (422, "Observation outside what the model can score"),
    "too-many-steps": (422, "Too many steps in one request"),
    "too-many-items": (422, "Too many items in one request"),
    "too-many-trajectories": (422, "Too many trajectories in one request"),
    "label-too-long": (422, "Labelled trajectory too long"),
    "return-not-finite": (422, "Return is not finite"),
    "episode-task-mismatch": (422, "Episode of another task"),
    "self-comparison": (422, "Preference between an episode and itself"),
    "rating-out-of-scale": (422, "Rating not on the task's scale"),
    "not-an-ensemble": (422, "Model is not an ensemble of the task"),
    "no-probes": (422, "Model's task has no scripted probes"),
    "session-limit": (429, "Session limit reached"),
    "internal-error": (500, "Internal server error"),
    "models-loading": (503, "Models are still loading"),
    "store-unavailable": (503, "Session store unavailable"),
    "label-store-unavailable": (503, "Label store unavailable"),
}


class ProblemError(Exception):
    """An error that becomes a problem+json response.

    Args:
        slug: a key of :data:`PROBLEMS` (sets ``type``, ``status`` and ``title``).
        detail: what happened and what to do, for a person.
        headers: extra response headers (``Retry-After``, ``WWW-Authenticate``).
        **extra: extension members of the problem object.
    """

    def __init__(
        self,
        slug: str,
        detail: str,
        *,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        if slug not in PROBLEMS:
            raise KeyError(f"unknown problem type {slug!r}")
        super().__init__(detail)
        self.slug = slug
        self.status, self.title = PROBLEMS[slug]
        self.detail = detail
        self.headers = headers or {}
        self.extra = extra

    def body(self, instance: str | None = None) -> dict[str, Any]:
        return problem_body(self.slug, self.detail, instance=instance, **self.extra)

    def __repr__(self) -> str:
        return f"ProblemError({self.slug!r}, {self.detail!r})"


def problem_body(
    slug: str, detail: str, *, instance: str | None = None, **extra: Any
) -> dict[str, Any]:
    """The JSON object of a problem of type ``slug``."""
    status, title = PROBLEMS[slug]
    body: dict[str, Any] = {
        "type": TYPE_PREFIX + slug,
        "title": title,
        "status": status,
        "detail": detail,
    }
    if instance is not None:
        body["instance"] = instance
    body.update(extra)
    return body


def _location(loc: Sequence[Any]) -> str:
    out = ""
    for p in (str(p) for p in loc if p != "body"):
        out += f"[{p}]" if p.isdigit() else (f".{p}" if out else p)
    return out or "body"


def problem_from_errors(errors: Sequence[Any]) -> ProblemError:
    """pydantic / FastAPI validation errors → 400 (bad JSON) or 422 (schema) problem."""
    bad_json = [e for e in errors if e.get("type") == "json_invalid"]
    if bad_json:
        reason = (bad_json[0].get("ctx") or {}).get("error") or bad_json[0].get("msg", "")
        return ProblemError(
            "malformed-json",
            f"the body is not valid JSON ({reason}); send a JSON object with Content-Type: "
            "application/json",
        )
    shown = [
        {"loc": _location(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
        for e in errors[:20]
    ]
    first = shown[0] if shown else {"loc": "body", "msg": "invalid"}
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return ProblemError(
        "invalid-request",
        f"{first['loc']}: {first['msg']}{more}; the request schemas are at /docs",
        errors=shown,
    )
