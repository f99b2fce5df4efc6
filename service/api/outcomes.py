"""The answers of stored labels and episodes: :func:`label_info`, :func:`outcome_body` and
:func:`batch_answer`, shared by ``POST /v1/labels``, ``POST /v1/episodes``,
``POST /v1/preferences`` and ``POST /v1/ratings``; :func:`scale_info` for
``PUT /v1/tasks/{name}/scale``.

A write that stored a row answers 201; a repeat of a stored row answers 200 with
``duplicate: true``. A batch answers 200 with ``{"items": […], "errors": n}``: each item is
its single-form answer body, or its problem object.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from spectator.service.api.responses import rfc3339
from spectator.service.labels.episode_intake import Outcome
from spectator.service.labels.episode_store import EpisodeWritten, ReturnWritten, Written
from spectator.service.labels.feedback_intake import FeedbackOutcome
from spectator.service.labels.feedback_store import (
    FeedbackWritten,
    PreferenceWritten,
    RatingWritten,
    StoredScale,
)
from spectator.service.labels.label_store import StoredLabel
from spectator.service.problem import ProblemError

__all__ = ["batch_answer", "label_info", "location", "outcome_body", "scale_info"]


def label_info(label: StoredLabel, duplicate: bool) -> dict[str, Any]:
    """A model-form label (``LabelInfo``)."""
    return {
        "label_id": label.label_id,
        "episode_id": label.episode_id,
        "model": label.model,
        "version": label.model_version,
        "source": label.source,
        "steps": label.steps,
        "return": label.ret,
        "session_id": label.session_id,
        "created_at": rfc3339(label.created_at),
        "duplicate": duplicate,
    }


def scale_info(scale: StoredScale, duplicate: bool) -> dict[str, Any]:
    """A task's rating scale (``ScaleInfo``)."""
    return {
        "task": scale.task,
        "scale": list(scale.scale),
        "created_at": rfc3339(scale.created_at),
        "duplicate": duplicate,
    }


def outcome_body(written: Written | FeedbackWritten) -> dict[str, Any]:
    """``EpisodeInfo``, ``TaskLabelInfo``, ``LabelInfo``, ``PreferenceInfo`` or ``RatingInfo``,
    as the write was."""
    duplicate = not written.created
    if isinstance(written, PreferenceWritten):
        p = written.preference
        return {
            "preference_id": p.preference_id,
            "task": p.task,
            "a": p.a,
            "b": p.b,
            "preferred": p.preferred,
            "source": p.source,
            "created_at": rfc3339(p.created_at),
            "duplicate": duplicate,
        }
    if isinstance(written, RatingWritten):
        rated = written.rating
        return {
            "episode_id": rated.episode_id,
            "task": rated.task,
            "rating": rated.level,
            "index": rated.rating,
            "source": rated.source,
            "steps": written.episode.steps,
            "created_at": rfc3339(rated.created_at),
            "duplicate": duplicate,
        }
    if isinstance(written, EpisodeWritten):
        e = written.episode
        return {
            "episode_id": e.episode_id,
            "task": e.task,
            "steps": e.steps,
            "source": e.source,
            "created_at": rfc3339(e.created_at),
            "duplicate": duplicate,
        }
    if isinstance(written, ReturnWritten):
        r = written.ret
        return {
            "episode_id": r.episode_id,
            "task": r.task,
            "return": r.ret,
            "source": r.source,
            "steps": written.episode.steps,
            "created_at": rfc3339(r.created_at),
            "duplicate": duplicate,
        }
    return label_info(written.label, duplicate)


def location(written: Written) -> dict[str, str] | None:
    """The ``Location`` header of a single write: a model-form label's, which
    ``GET /v1/labels/{episode_id}`` reads back (episodes have no such route)."""
    if isinstance(written, EpisodeWritten | ReturnWritten):
        return None
    return {"Location": f"/v1/labels/{written.label.episode_id}"}


def batch_answer(outcomes: Sequence[Outcome | FeedbackOutcome]) -> dict[str, Any]:
    """``{"items": […], "errors": n}``."""
    items = [o.body() if isinstance(o, ProblemError) else outcome_body(o) for o in outcomes]
    errors = sum(isinstance(o, ProblemError) for o in outcomes)
    return {"items": items, "errors": errors}
