"""Tasks: :class:`TaskService` knows the built-in tasks and stores user tasks, and counts
their episodes and labels of every kind (returns, preferences, ratings by level).

Built-in tasks are ``spectator.tasks.registry.TASKS`` (D = the number of their feature
names) and are never stored; a user task is created by ``POST /v1/tasks`` and can never take
a built-in name (409 ``task-conflict``, as for a stored task of another spec). A task's
spec never changes once created, so a user task, once found, is kept in memory: the
episode routes check every item against its task without a database read.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from spectator.labelstore import DEFAULT_SCALE, model_task
from spectator.service.labels.episode_store import EpisodeStore, TaskCounts
from spectator.service.labels.feedback_store import FeedbackCounts, FeedbackStore
from spectator.service.labels.store_call import in_thread
from spectator.service.labels.task_schemas import TaskRequest
from spectator.service.labels.task_store import (
    StoredTask,
    TaskConflictError,
    TaskDef,
    TaskStore,
)
from spectator.service.problem import ProblemError
from spectator.service.registry import ModelRegistry
from spectator.tasks.registry import TASKS

__all__ = ["BUILTIN_TASKS", "TaskService", "describe"]

#: The library's tasks as specs.
BUILTIN_TASKS: Mapping[str, TaskDef] = {
    name: TaskDef(name, spec.obs_dim, tuple(spec.obs_names), spec.summary)
    for name, spec in TASKS.items()
}


def describe(spec: TaskDef) -> str:
    """``cart (4 features: x, v, angle, omega)`` for messages."""
    names = f": {', '.join(spec.obs_names)}" if spec.obs_names else ""
    return f"{spec.name} ({spec.obs_dim} features{names})"


class TaskService:
    """Task specs (built-in and stored), their counts and models; raises :class:`ProblemError`."""

    def __init__(
        self,
        store: TaskStore,
        episodes: EpisodeStore,
        registry: ModelRegistry,
        feedback: FeedbackStore | None = None,
    ) -> None:
        self.store = store
        self.episodes = episodes
        self.registry = registry
        self.feedback = feedback if feedback is not None else FeedbackStore(episodes.labels)
        self._known: dict[str, TaskDef] = {}

    # -- specs ----------------------------------------------------------------------------------
    async def find(self, name: str) -> TaskDef | None:
        """The spec of a built-in or user task, or None."""
        builtin = BUILTIN_TASKS.get(name)
        if builtin is not None:
            return builtin
        known = self._known.get(name)
        if known is not None:
            return known
        stored: StoredTask | None = await in_thread(self.store.get, name)
        if stored is None:
            return None
        self._known[name] = stored.spec
        return stored.spec

    async def spec(self, name: str) -> TaskDef:
        """The spec of ``name``; 404 ``task-not-found`` for an unknown task."""
        found = await self.find(name)
        if found is None:
            raise ProblemError(
                "task-not-found",
                f"no task {name!r}: it is neither built in nor created; create it with "
                "POST /v1/tasks {name, obs_dim}, or see GET /v1/tasks",
                task=name,
            )
        return found

    async def create(self, body: TaskRequest) -> tuple[dict[str, Any], bool]:
        """``POST /v1/tasks``: the task and whether this request created it."""
        names = tuple(body.obs_names) if body.obs_names is not None else None
        spec = TaskDef(body.name, body.obs_dim, names, body.description)
        builtin = BUILTIN_TASKS.get(spec.name)
        if builtin is not None:
            raise ProblemError(
                "task-conflict",
                f"{spec.name!r} is a built-in task, {describe(builtin)}; a user task needs "
                "a name of its own",
                task=spec.name,
            )
        try:
            stored, created = await in_thread(self.store.create, spec)
        except TaskConflictError as exc:
            raise ProblemError(
                "task-conflict",
                f"task {spec.name!r} exists with another spec, {describe(exc.existing.spec)} "
                "(with its description); a task never changes: create one under a new name",
                task=spec.name,
            ) from None
        self._known[spec.name] = stored.spec
        return await self.info(spec.name, stored.spec), created

    # -- reads ----------------------------------------------------------------------------------
    def _models(self) -> dict[str, list[str]]:
        models: dict[str, list[str]] = {}
        for name in self.registry.names():
            models.setdefault(model_task(name), []).append(name)
        return models

    @staticmethod
    def _labels(counts: TaskCounts, feedback: FeedbackCounts) -> dict[str, int]:
        return {
            "return": counts.labels,
            "preference": feedback.preferences,
            "rating": feedback.ratings,
        }

    def _info(
        self,
        spec: TaskDef,
        counts: TaskCounts,
        feedback: FeedbackCounts,
        models: Mapping[str, list[str]],
    ) -> dict[str, Any]:
        scale = feedback.scale if feedback.scale is not None else DEFAULT_SCALE
        ratings = {level: feedback.rating_levels.get(i, 0) for i, level in enumerate(scale)}
        return {
            "name": spec.name,
            "obs_dim": spec.obs_dim,
            "obs_names": list(spec.obs_names) if spec.obs_names is not None else None,
            "description": spec.description,
            "builtin": spec.name in BUILTIN_TASKS,
            "episodes": counts.episodes,
            "labels": self._labels(counts, feedback),
            "by_source": {
                "return": dict(counts.label_sources),
                "preference": dict(feedback.preference_sources),
                "rating": dict(feedback.rating_sources),
            },
            "scale": list(scale),
            "ratings": ratings,
            "models": list(models.get(spec.name, [])),
        }

    async def _counts(
        self, task: str | None
    ) -> tuple[dict[str, TaskCounts], dict[str, FeedbackCounts]]:
        counts: dict[str, TaskCounts] = await in_thread(self.episodes.counts, task)
        feedback: dict[str, FeedbackCounts] = await in_thread(self.feedback.counts, task)
        return counts, feedback

    async def info(self, name: str, spec: TaskDef | None = None) -> dict[str, Any]:
        """``GET /v1/tasks/{name}``."""
        spec = spec if spec is not None else await self.spec(name)
        counts, feedback = await self._counts(name)
        return self._info(
            spec,
            counts.get(name, TaskCounts()),
            feedback.get(name, FeedbackCounts()),
            self._models(),
        )

    async def counts(self, task: str | None = None) -> dict[str, dict[str, Any]]:
        """``GET /v1/labels/stats``' ``tasks``: episodes and labels by kind per task."""
        counts, feedback = await self._counts(task)
        judged = {n for n, f in feedback.items() if f.preferences or f.ratings}
        return {
            name: {
                "episodes": counts.get(name, TaskCounts()).episodes,
                "labels": self._labels(
                    counts.get(name, TaskCounts()), feedback.get(name, FeedbackCounts())
                ),
            }
            for name in sorted(set(counts) | judged)
        }

    async def all(self) -> list[dict[str, Any]]:
        """``GET /v1/tasks``: built-in tasks first (in the library's order), then by name."""
        stored: list[StoredTask] = await in_thread(self.store.all)
        counts, feedback = await self._counts(None)
        models = self._models()
        specs = [*BUILTIN_TASKS.values(), *(t.spec for t in stored)]
        return [
            self._info(
                s, counts.get(s.name, TaskCounts()), feedback.get(s.name, FeedbackCounts()), models
            )
            for s in specs
        ]
