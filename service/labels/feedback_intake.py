"""Preference and rating intake: :class:`FeedbackService` checks preferences, ratings and
rating scales against their task and stores them, singly or in batches.

Before anything is written, an item is checked: its task must exist (404
``task-not-found``); an inline episode (observations instead of an episode id) is checked
as ``POST /v1/episodes`` checks one (422 ``observation-length``, ``observation-not-finite``,
``label-too-long``…, the detail naming ``a``, ``b`` or ``observations``) and gets the id
``obs-<32 hex digits of its digest>`` (a retry stores it once); a preference compares two
different episodes (422 ``self-comparison``). Then, in the write's transaction: a referenced
episode must be stored (404 ``episode-not-found``) and belong to the item's task (422
``episode-task-mismatch``), a rating must be a level of the task's scale (422
``rating-out-of-scale``), and the idempotency rules of
:mod:`spectator.service.labels.feedback_store` apply (409 ``preference-conflict``,
``rating-conflict``, ``episode-conflict``).

A batch (``{"preferences": […]}``, ``{"ratings": […]}``) checks every item on its own (its
schema too), stores the good ones in one transaction and answers each item with its result
or its problem, as ``POST /v1/labels`` does.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

from prometheus_client import Counter

from spectator.labelstore import DEFAULT_SCALE
from spectator.service.labels.episode_intake import EpisodeService, new_episode
from spectator.service.labels.episode_store import (
    EpisodeConflictError,
    EpisodeMissingError,
)
from spectator.service.labels.feedback_schemas import (
    PreferenceRequest,
    RatingRequest,
    ScaleRequest,
)
from spectator.service.labels.feedback_store import (
    EpisodeRef,
    EpisodeTaskError,
    FeedbackStore,
    FeedbackWrite,
    FeedbackWritten,
    NewPreference,
    NewRating,
    PreferenceConflictError,
    PreferenceWritten,
    RatingConflictError,
    RatingScaleError,
    RatingWritten,
    ScaleConflictError,
    StoredScale,
)
from spectator.service.labels.intake_base import (
    BatchIntake,
    episode_conflict_problem,
    episode_missing_problem,
)
from spectator.service.labels.label_store import LabelStoreError
from spectator.service.labels.store_call import in_thread
from spectator.service.labels.task_intake import TaskService
from spectator.service.labels.task_store import TaskDef
from spectator.service.metrics import Metrics
from spectator.service.problem import ProblemError

__all__ = ["FeedbackOutcome", "FeedbackService", "inline_episode_id"]

#: What one item answers: what was written, or its problem.
FeedbackOutcome = FeedbackWritten | ProblemError


def inline_episode_id(digest: str) -> str:
    """The id of an episode sent inline with a preference or a rating: ``obs-`` and the first
    32 hex digits of its :func:`~spectator.labelstore.episode_digest`."""
    return "obs-" + digest[:32]


def _levels(scale: Sequence[str]) -> str:
    return ", ".join(f"{i} {name!r}" for i, name in enumerate(scale))


class FeedbackService(BatchIntake[FeedbackWrite, FeedbackWritten]):
    """Validates preferences, ratings and scales and writes them; raises :class:`ProblemError`."""

    _answers = (ProblemError, PreferenceWritten, RatingWritten)

    def __init__(
        self,
        tasks: TaskService,
        episodes: EpisodeService,
        store: FeedbackStore,
        metrics: Metrics,
    ) -> None:
        self.tasks = tasks
        self.episodes = episodes
        self.store: FeedbackStore = store
        self.preferences_stored = Counter(
            "spectator_preferences_stored",
            "Pairwise preferences stored (new rows; repeats are not counted).",
            ("task", "source"),
            registry=metrics.registry,
        )
        self.ratings_stored = Counter(
            "spectator_ratings_stored",
            "Ratings of stored episodes stored (new rows; repeats are not counted).",
            ("task", "source"),
            registry=metrics.registry,
        )

    # -- checks ---------------------------------------------------------------------------------
    def _ref(
        self,
        spec: TaskDef,
        value: str | list[list[float]] | None,
        what: str,
        source: str,
        episode_id: str | None = None,
    ) -> EpisodeRef:
        """An episode id, or inline observations checked against ``spec`` (422 naming
        ``what``) and made into the episode to store."""
        if isinstance(value, str):
            return EpisodeRef(value)
        if value is None:
            assert episode_id is not None  # the schema asks for one of them
            return EpisodeRef(episode_id)
        try:
            x = self.episodes.observations(spec, value)
        except ProblemError as problem:
            detail = problem.detail.replace("observations", what, 1)
            raise ProblemError(
                problem.slug, detail, headers=problem.headers, **problem.extra
            ) from None
        new = new_episode(spec, x, episode_id, source, make_id=inline_episode_id)
        return EpisodeRef(new.episode_id, new)

    async def _prepare_preference(self, body: PreferenceRequest) -> NewPreference:
        spec = await self.tasks.spec(body.task)
        a = self._ref(spec, body.a, "a", body.source)
        b = self._ref(spec, body.b, "b", body.source)
        if a.episode_id == b.episode_id:
            inline = " (the same observations)" if a.new is not None and b.new is not None else ""
            raise ProblemError(
                "self-comparison",
                f"a and b are the same episode, {a.episode_id!r}{inline}: a preference compares "
                "two different episodes",
                episode_id=a.episode_id,
            )
        preference_id = body.preference_id or uuid.uuid4().hex
        return NewPreference(preference_id, spec.name, a, b, body.preferred, body.source)

    async def _prepare_rating(self, body: RatingRequest) -> NewRating:
        spec = await self.tasks.spec(body.task)
        episode = self._ref(spec, body.observations, "observations", body.source, body.episode_id)
        return NewRating(spec.name, episode, body.rating, body.source)

    # -- writes: results and problems -------------------------------------------------------------
    @staticmethod
    def _problem(error: LabelStoreError) -> ProblemError:
        if isinstance(error, EpisodeMissingError):
            return episode_missing_problem(
                error.episode_id, "send its observations instead of its id"
            )
        if isinstance(error, EpisodeTaskError):
            e = error.episode
            return ProblemError(
                "episode-task-mismatch",
                f"episode {e.episode_id!r} is an episode of task {e.task!r}, not {error.task!r}: "
                "preferences and ratings compare episodes of their own task only",
                episode_id=e.episode_id,
                episode_task=e.task,
                task=error.task,
            )
        if isinstance(error, EpisodeConflictError):
            return episode_conflict_problem(
                error.existing,
                "",
                "send its id alone to refer to it, or other observations under a new episode_id",
            )
        if isinstance(error, PreferenceConflictError):
            p = error.existing
            return ProblemError(
                "preference-conflict",
                f"preference_id {p.preference_id!r} is already stored with other content (task "
                f"{p.task}, a {p.a!r}, b {p.b!r}, preferred {p.preferred!r}, source "
                f"{p.source!r}); a retry must resend exactly the same preference, and a new "
                "preference needs a new preference_id",
                preference_id=p.preference_id,
            )
        if isinstance(error, RatingConflictError):
            r = error.existing
            return ProblemError(
                "rating-conflict",
                f"episode {r.episode_id!r} is already rated {r.level!r} (index {r.rating}, "
                f"source {r.source!r}); an episode has one rating: a retry must resend exactly "
                "the same rating",
                episode_id=r.episode_id,
            )
        if isinstance(error, RatingScaleError):
            which = "its scale" if error.set else "the default scale (no scale is set)"
            return ProblemError(
                "rating-out-of-scale",
                f"rating {error.rating!r} is not on task {error.task}'s scale: {which} has the "
                f"levels {_levels(error.scale)}, worst first; rate by a level's name or index",
                scale=list(error.scale),
            )
        raise error

    def _count(self, written: FeedbackWritten) -> None:
        for e in written.new_episodes:
            self.episodes.episodes_stored.labels(e.task, e.source).inc()
        if not written.created:
            return
        if isinstance(written, PreferenceWritten):
            p = written.preference
            self.preferences_stored.labels(p.task, p.source).inc()
        else:
            r = written.rating
            self.ratings_stored.labels(r.task, r.source).inc()

    # -- the calls ------------------------------------------------------------------------------
    async def prefer(self, body: PreferenceRequest) -> FeedbackWritten:
        """``POST /v1/preferences`` (one): the stored preference, or a raised problem."""
        return await self._single(await self._prepare_preference(body))

    async def rate(self, body: RatingRequest) -> FeedbackWritten:
        """``POST /v1/ratings`` (one): the stored rating, or a raised problem."""
        return await self._single(await self._prepare_rating(body))

    async def prefer_batch(self, items: Sequence[dict[str, Any]]) -> list[FeedbackOutcome]:
        """``POST /v1/preferences {"preferences": […]}``: each item's outcome, in order."""
        return await self._batch(items, lambda _: PreferenceRequest, self._prepare_preference)

    async def rate_batch(self, items: Sequence[dict[str, Any]]) -> list[FeedbackOutcome]:
        """``POST /v1/ratings {"ratings": […]}``: each item's outcome, in order."""
        return await self._batch(items, lambda _: RatingRequest, self._prepare_rating)

    async def set_scale(self, task: str, body: ScaleRequest) -> tuple[StoredScale, bool]:
        """``PUT /v1/tasks/{name}/scale``: the task's scale and whether this request set it."""
        spec = await self.tasks.spec(task)
        scale = tuple(body.scale)
        try:
            return await in_thread(self.store.set_scale, spec.name, scale)
        except ScaleConflictError as exc:
            e = exc.existing
            default = ""
            if e.scale == DEFAULT_SCALE:
                default = " (the default, which the task's first rating fixes when none is set)"
            raise ProblemError(
                "scale-conflict",
                f"task {spec.name}'s scale is set already, to {list(e.scale)}{default}; a scale "
                "never changes, so that the stored ratings keep their meaning",
                task=spec.name,
                scale=list(e.scale),
            ) from None
