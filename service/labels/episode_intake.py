"""Episode intake: :class:`EpisodeService` checks episodes and labels against their task, and
stores them, singly or in batches, and the episodes recorded sessions leave behind.

An episode is checked before anything is written: its task must exist (404
``task-not-found``); it holds 1 to ``max_label_steps`` observations (422 ``invalid-request``
when empty, ``label-too-long`` beyond); each has the task's D features (422
``observation-length``: "task cart observes 4 features, got 3") and is finite in float32
(422 ``observation-not-finite``); a return is a finite number (422 ``return-not-finite``).

A batch (``{"episodes": […]}``, ``{"labels": […]}``) checks every item on its own (its
schema too), stores the good ones in one transaction and answers each item with its result
or its problem: a bad item stores nothing of itself, and the others are stored. Every item
is idempotent by ``episode_id``, so a retried batch is stored once.

A ``record: true`` session becomes an episode of its model's task (``model_task``) when it
is deleted or expires (:meth:`EpisodeService.store_sessions`, handed to the session service
as its sink): episode id = session id, source ``session``, its D the model's. A served
model's task need not be defined for that (its episodes are kept); a defined task that
observes another D refuses them (logged). If the label database is down then, the episodes
wait in memory (a bounded queue) and are stored at the next sweep.
"""

from __future__ import annotations

import logging
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from prometheus_client import Counter

from spectator.labelstore import encode_observations, episode_digest, model_task
from spectator.service.labels.episode_schemas import EpisodeRequest
from spectator.service.labels.episode_store import (
    AddEpisode,
    AddLabel,
    AddLabelledEpisode,
    AddReturn,
    EpisodeConflictError,
    EpisodeMissingError,
    EpisodeStore,
    EpisodeWritten,
    LabelWritten,
    NewEpisode,
    NewReturn,
    ReturnConflictError,
    ReturnWritten,
    Write,
    Written,
)
from spectator.service.labels.intake_base import (
    BatchIntake,
    episode_conflict_problem,
    episode_missing_problem,
)
from spectator.service.labels.label_intake import LabelService
from spectator.service.labels.label_schemas import (
    EpisodeLabelRequest,
    LabelRequest,
    TaskLabelRequest,
)
from spectator.service.labels.label_store import LabelConflictError, LabelStoreError
from spectator.service.labels.task_intake import TaskService
from spectator.service.labels.task_store import TaskDef
from spectator.service.metrics import Metrics
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32
from spectator.service.session_record import SessionRecord
from spectator.service.settings import Settings

__all__ = ["EpisodeService", "Outcome", "label_form", "new_episode"]

log = logging.getLogger(__name__)

#: What one item answers: what was written, or its problem.
Outcome = Written | ProblemError

_PENDING_LIMIT = 1000  # session episodes kept while the label database is down
_WRITE_CHUNK = 1000  # items per transaction for session episodes


def label_form(body: dict[str, Any]) -> type[LabelRequest | TaskLabelRequest | EpisodeLabelRequest]:
    """Which form of ``POST /v1/labels`` a JSON object is, by its members.

    ``model`` → the model form; ``task`` → the task form; an ``episode_id`` without
    ``observations`` → the episode form; anything else is checked as the model form, so a
    body missing its ``model`` hears that, as it always has.
    """
    if "model" in body:
        return LabelRequest
    if "task" in body:
        return TaskLabelRequest
    if "episode_id" in body and "observations" not in body:
        return EpisodeLabelRequest
    return LabelRequest


def new_episode(
    spec: TaskDef,
    x: F32,
    episode_id: str | None,
    source: str,
    session_id: str | None = None,
    make_id: Callable[[str], str] | None = None,
) -> NewEpisode:
    """The episode ``x`` of ``spec``, ready to store: under ``episode_id``, else under
    ``make_id(digest)``, else a random id."""
    # -0.0 is stored (and digested) as 0.0, so a retry may send either; the digest
    # itself is unchanged, so the rows stored before still verify.
    x = x + np.float32(0.0)
    digest = episode_digest(spec.name, x)
    if not episode_id:
        episode_id = make_id(digest) if make_id is not None else uuid.uuid4().hex
    return NewEpisode(
        episode_id=episode_id,
        task=spec.name,
        source=source,
        steps=int(x.shape[0]),
        obs_dim=int(x.shape[1]),
        observations=encode_observations(x),
        digest=digest,
        session_id=session_id,
    )


class EpisodeService(BatchIntake[Write, Written]):
    """Validates episodes and task-form labels and writes them; raises :class:`ProblemError`."""

    _answers = (ProblemError, EpisodeWritten, ReturnWritten, LabelWritten)

    def __init__(
        self,
        settings: Settings,
        tasks: TaskService,
        store: EpisodeStore,
        labels: LabelService,
        metrics: Metrics,
    ) -> None:
        self.tasks = tasks
        self.store: EpisodeStore = store
        self.labels = labels
        self.max_steps = settings.max_label_steps
        self._pending: deque[NewEpisode] = deque()
        self.episodes_stored = Counter(
            "spectator_episodes_stored",
            "Episodes stored (new rows; repeats are not counted).",
            ("task", "source"),
            registry=metrics.registry,
        )
        self.returns_stored = Counter(
            "spectator_returns_stored",
            "Return labels of stored episodes stored (new rows; repeats are not counted).",
            ("task", "source"),
            registry=metrics.registry,
        )

    # -- checks ---------------------------------------------------------------------------------
    def observations(self, spec: TaskDef, rows: Sequence[Sequence[float]]) -> F32:
        """JSON rows → float32 (T, D) for ``spec``, or the 422 naming the first bad row."""
        steps = len(rows)
        if steps == 0:
            raise ProblemError(
                "invalid-request", "observations is empty: an episode needs at least one"
            )
        if steps > self.max_steps:
            raise ProblemError(
                "label-too-long",
                f"observations has {steps} steps; this server stores trajectories of at most "
                f"{self.max_steps} steps (SPECTATOR_MAX_LABEL_STEPS)",
                limit=self.max_steps,
                steps=steps,
            )
        for i, row in enumerate(rows):
            if len(row) != spec.obs_dim:
                raise ProblemError(
                    "observation-length",
                    f"observations[{i}]: task {spec.name} observes {spec.obs_dim} features, "
                    f"got {len(row)}",
                    expected=spec.obs_dim,
                    got=len(row),
                )
        with np.errstate(over="ignore", invalid="ignore"):  # reported below, with a reason
            x = np.asarray(rows, dtype=np.float32).reshape(steps, spec.obs_dim)
        finite = np.isfinite(x)
        if not finite.all():
            i, j = (int(k) for k in np.argwhere(~finite)[0])
            name = f" ({spec.obs_names[j]})" if spec.obs_names else ""
            raise ProblemError(
                "observation-not-finite",
                f"observations[{i}][{j}]{name} is {rows[i][j]!r}, which is not a finite "
                "float32 (NaN, ±inf and magnitudes over 3.4e38 are refused)",
                at=[i, j],
            )
        return x

    @staticmethod
    def _episode(
        spec: TaskDef, x: F32, episode_id: str | None, source: str, session_id: str | None = None
    ) -> NewEpisode:
        return new_episode(spec, x, episode_id, source, session_id)

    # -- items: checked into writes ---------------------------------------------------------------
    async def _prepare_episode(self, body: EpisodeRequest) -> Write:
        spec = await self.tasks.spec(body.task)
        x = self.observations(spec, body.observations)
        return AddEpisode(self._episode(spec, x, body.episode_id, body.source))

    async def _prepare_label(
        self, body: LabelRequest | TaskLabelRequest | EpisodeLabelRequest
    ) -> Write:
        if isinstance(body, LabelRequest):
            return AddLabel(await self.labels.prepare(body))
        if isinstance(body, EpisodeLabelRequest):
            self.labels.check_return(body.return_)
            return AddReturn(NewReturn(body.episode_id, float(body.return_), body.source))
        spec = await self.tasks.spec(body.task)
        x = self.observations(spec, body.observations)
        self.labels.check_return(body.return_)
        episode = self._episode(spec, x, body.episode_id, body.source)
        return AddLabelledEpisode(episode, NewReturn(episode.episode_id, body.return_, body.source))

    # -- writes: results and problems -------------------------------------------------------------
    def _problem(self, error: LabelStoreError) -> ProblemError:
        if isinstance(error, EpisodeConflictError):
            e = error.existing
            origin = f" from session {e.session_id}" if e.session_id else ""
            return episode_conflict_problem(
                e,
                origin,
                "a retry must resend exactly the same observations, and a new episode needs "
                "a new episode_id",
            )
        if isinstance(error, ReturnConflictError):
            r = error.existing
            return ProblemError(
                "label-conflict",
                f"episode {r.episode_id!r} is already labelled with return {r.ret:.6g} (source "
                f"{r.source!r}); a retry must resend exactly the same label",
                episode_id=r.episode_id,
            )
        if isinstance(error, EpisodeMissingError):
            return episode_missing_problem(
                error.episode_id,
                "label it with its observations (POST /v1/labels {task, observations, return})",
            )
        if isinstance(error, LabelConflictError):
            return self.labels.conflict(error.existing)
        raise error

    def _count(self, written: Written) -> None:
        if not written.created:
            return
        if isinstance(written, EpisodeWritten):
            e = written.episode
            self.episodes_stored.labels(e.task, e.source).inc()
        elif isinstance(written, ReturnWritten):
            r = written.ret
            self.returns_stored.labels(r.task, r.source).inc()
        elif isinstance(written, LabelWritten):
            label = written.label
            self.labels.stored.labels(label.model, label.source).inc()

    # -- the calls ------------------------------------------------------------------------------
    async def add(self, body: EpisodeRequest) -> Written:
        """``POST /v1/episodes`` (one): the stored episode, or a raised problem."""
        return await self._single(await self._prepare_episode(body))

    async def label(self, body: TaskLabelRequest | EpisodeLabelRequest) -> Written:
        """``POST /v1/labels`` in the task or episode form."""
        return await self._single(await self._prepare_label(body))

    async def add_batch(self, items: Sequence[dict[str, Any]]) -> list[Outcome]:
        """``POST /v1/episodes {"episodes": […]}``: each item's outcome, in order."""
        return await self._batch(items, lambda _: EpisodeRequest, self._prepare_episode)

    async def label_batch(self, items: Sequence[dict[str, Any]]) -> list[Outcome]:
        """``POST /v1/labels {"labels": […]}``: each item's outcome, in order."""
        return await self._batch(items, label_form, self._prepare_label)

    # -- recorded sessions ----------------------------------------------------------------------
    async def _session_episode(self, rec: SessionRecord, raw: bytes) -> NewEpisode | None:
        steps = rec.t
        if steps == 0:
            return None
        if steps > self.max_steps:
            log.info(
                "session %s ran %d steps, more than the %d kept: not stored as an episode",
                rec.session_id,
                steps,
                self.max_steps,
            )
            return None
        dim, rest = divmod(len(raw), 4 * steps)
        if rest or dim == 0:
            log.warning(
                "session %s: %d recorded bytes do not hold %d steps; not stored as an episode",
                rec.session_id,
                len(raw),
                steps,
            )
            return None
        task = model_task(rec.model)
        try:
            spec = await self.tasks.find(task)
        except ProblemError:  # the database is down: the write will wait for it
            spec = None
        if spec is None:
            spec = TaskDef(task, dim)  # a served model's task that is not defined: kept
        elif spec.obs_dim != dim:
            log.warning(
                "session %s on %s observed %d features, but task %s has %d: not stored",
                rec.session_id,
                rec.model,
                dim,
                task,
                spec.obs_dim,
            )
            return None
        x = np.frombuffer(raw, "<f4").reshape(steps, dim)
        return self._episode(spec, x, rec.session_id, "session", rec.session_id)

    async def store_sessions(self, ended: Sequence[tuple[SessionRecord, bytes]]) -> None:
        """Stores the episodes of recorded sessions that ended (deleted or expired).

        Never raises for the database: while it is down the episodes wait (at most
        1000, the oldest dropped first) and are written by :meth:`retry_pending`.
        """
        episodes: list[NewEpisode] = []
        for rec, raw in ended:
            episode = await self._session_episode(rec, raw)
            if episode is not None:
                episodes.append(episode)
        await self._store_episodes(episodes)

    async def retry_pending(self) -> None:
        """Writes the session episodes that waited for the label database."""
        if self._pending:
            episodes = list(self._pending)
            self._pending.clear()
            await self._store_episodes(episodes)

    async def _store_episodes(self, episodes: list[NewEpisode]) -> None:
        for at in range(0, len(episodes), _WRITE_CHUNK):
            chunk = episodes[at : at + _WRITE_CHUNK]
            try:
                outcomes = await self._write([AddEpisode(e) for e in chunk])
            except ProblemError as problem:
                self._wait(chunk, problem)
                continue
            for episode, outcome in zip(chunk, outcomes, strict=True):
                if isinstance(outcome, ProblemError):
                    log.warning(
                        "session %s not stored as an episode: %s", episode.session_id, outcome
                    )

    def _wait(self, episodes: list[NewEpisode], problem: ProblemError) -> None:
        for episode in episodes:
            if len(self._pending) >= _PENDING_LIMIT:
                dropped = self._pending.popleft()
                log.error("session %s lost: its episode waited too long", dropped.session_id)
            self._pending.append(episode)
        log.warning(
            "%d session episodes wait for the label store (%s)", len(self._pending), problem
        )
