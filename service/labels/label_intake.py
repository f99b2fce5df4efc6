"""Label intake: :class:`LabelService` checks a label against its model and stores it.

A label is a whole trajectory and its return. Before anything is written:

- the model must be served (404) and, at the version checked (the latest unless pinned),
  observe D features: every observation must have length D and be finite in float32 (422,
  naming the first bad one);
- the trajectory holds 1 to ``max_label_steps`` observations (422 ``label-too-long``
  beyond), and the return is a finite number (422 ``return-not-finite``).

``POST /v1/sessions/{id}/label`` labels what a ``record: true`` session streamed. Its
episode id defaults to ``session-<id>``, so a retried call is stored once even after the
session has been closed or has expired: a retry is recognised from the stored row
(same session, return and source) before the session is looked at.
"""

from __future__ import annotations

import math
import uuid
from typing import Any

import numpy as np
from prometheus_client import Counter

from spectator.labelstore import content_digest, encode_observations
from spectator.service.labels.label_schemas import LabelRequest, SessionLabelRequest
from spectator.service.labels.label_store import (
    LabelConflictError,
    LabelStore,
    NewLabel,
    StoredLabel,
)
from spectator.service.labels.store_call import in_thread
from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.sessions import SessionService
from spectator.service.settings import Settings

__all__ = ["LabelService"]


class LabelService:
    """Validates labels and writes them to a :class:`LabelStore`; raises :class:`ProblemError`."""

    def __init__(
        self,
        settings: Settings,
        store: LabelStore,
        models: ModelResolver,
        sessions: SessionService,
        metrics: Metrics,
    ) -> None:
        self.settings = settings
        self.store = store
        self.models = models
        self.sessions = sessions
        self.max_steps = settings.max_label_steps
        self.stored = Counter(
            "spectator_labels_stored",
            "Labels stored (new rows; repeats of a stored label are not counted).",
            ("model", "source"),
            registry=metrics.registry,
        )

    # -- the store, with the service's errors -------------------------------------------------
    async def _call(self, fn: Any, *args: Any) -> Any:
        return await in_thread(fn, *args)

    def count_stored(self, label: NewLabel) -> None:
        """Counts a label newly stored (by this service or in a batch)."""
        self.stored.labels(label.model, label.source).inc()

    async def _add(self, label: NewLabel) -> tuple[StoredLabel, bool]:
        try:
            stored, created = await self._call(self.store.add, label)
        except LabelConflictError as exc:
            raise self.conflict(exc.existing) from None
        if created:
            self.count_stored(label)
        return stored, created

    @staticmethod
    def conflict(existing: StoredLabel) -> ProblemError:
        """The 409 for a model-form label whose episode id is stored with other content."""
        origin = f" from session {existing.session_id}" if existing.session_id else ""
        return ProblemError(
            "label-conflict",
            f"episode_id {existing.episode_id!r} is already stored{origin} with other content "
            f"({existing.model}, {existing.steps} steps, return {existing.ret:.6g}, source "
            f"{existing.source!r}); a retry must resend exactly the same label, and a new "
            "episode needs a new episode_id",
            episode_id=existing.episode_id,
        )

    # -- checks -------------------------------------------------------------------------------
    def check_length(self, steps: int, what: str) -> None:
        """422 for an empty trajectory or one over ``max_label_steps``."""
        if steps == 0:
            raise ProblemError(
                "invalid-request", f"{what} is empty: a label needs at least one observation"
            )
        if steps > self.max_steps:
            raise ProblemError(
                "label-too-long",
                f"{what} has {steps} steps; this server stores trajectories of at most "
                f"{self.max_steps} steps (SPECTATOR_MAX_LABEL_STEPS)",
                limit=self.max_steps,
                steps=steps,
            )

    @staticmethod
    def check_return(ret: float) -> None:
        """422 for a return that is not a finite number."""
        if not math.isfinite(ret):
            raise ProblemError(
                "return-not-finite",
                f"return is {ret!r}: a label's return must be a finite number",
            )

    def _new(
        self,
        served: ServedModel,
        x: F32,
        ret: float,
        episode_id: str,
        source: str,
        session_id: str | None = None,
    ) -> NewLabel:
        # -0.0 is stored (and digested) as 0.0, so a retry may send either; the digest
        # itself is unchanged, so the rows stored before still verify.
        x, ret = x + np.float32(0.0), float(ret) + 0.0
        return NewLabel(
            episode_id=episode_id,
            model=served.name,
            model_version=served.version,
            source=source,
            ret=ret,
            steps=int(x.shape[0]),
            obs_dim=int(x.shape[1]),
            observations=encode_observations(x),
            digest=content_digest(served.name, source, ret, x),
            session_id=session_id,
        )

    # -- the calls ----------------------------------------------------------------------------
    async def prepare(self, body: LabelRequest) -> NewLabel:
        """The checked model-form label, ready to store; raises :class:`ProblemError`."""
        served = await self.models.resolve(body.model, body.version)
        self.check_length(len(body.observations), "observations")
        x = served.observations(body.observations)
        self.check_return(body.return_)
        episode_id = body.episode_id or uuid.uuid4().hex
        return self._new(served, x, body.return_, episode_id, body.source)

    async def submit(self, body: LabelRequest) -> tuple[StoredLabel, bool]:
        """``POST /v1/labels``: the stored label and whether this request stored it."""
        return await self._add(await self.prepare(body))

    async def submit_session(
        self, session_id: str, body: SessionLabelRequest
    ) -> tuple[StoredLabel, bool]:
        """``POST /v1/sessions/{id}/label``: labels a recorded session's observations."""
        self.sessions.check_id(session_id)
        self.check_return(body.return_)
        episode_id = body.episode_id or f"session-{session_id}"
        existing: StoredLabel | None = await self._call(self.store.get, episode_id)
        if existing is not None:
            same = (
                existing.session_id == session_id
                and existing.ret == float(body.return_)
                and existing.source == body.source
            )
            if same:
                return existing, False
            raise self.conflict(existing)
        rec = await self.sessions.get(session_id)
        if not rec.record:
            raise ProblemError(
                "session-not-recorded",
                f"session {session_id} was created without record: true, so the server did "
                "not keep its observations; create sessions with record: true to label them, "
                "or send the trajectory itself to POST /v1/labels",
                session_id=session_id,
            )
        self.check_length(rec.t, f"session {session_id}")
        served = await self.models.pinned(rec.model, rec.version)
        x = await self.sessions.recorded(session_id)
        if x.shape[0] != rec.t:
            raise ProblemError(
                "label-too-long",
                f"session {session_id} has {rec.t} steps but {x.shape[0]} were recorded; "
                "send the trajectory to POST /v1/labels instead",
                limit=self.max_steps,
                steps=rec.t,
            )
        label = self._new(served, x, body.return_, episode_id, body.source, session_id)
        return await self._add(label)

    async def get(self, episode_id: str) -> StoredLabel:
        found: StoredLabel | None = await self._call(self.store.get, episode_id)
        if found is None:
            raise ProblemError(
                "label-not-found",
                f"no label with episode_id {episode_id!r} is stored",
                episode_id=episode_id,
            )
        return found

    async def stats(self, model: str | None = None) -> dict[str, Any]:
        """``GET /v1/labels/stats``: labels and steps per model, labels per source."""
        rows: list[tuple[str, str, int, int]] = await self._call(self.store.stats, model)
        models: dict[str, dict[str, Any]] = {}
        for name, source, labels, steps in rows:
            entry = models.setdefault(name, {"labels": 0, "steps": 0, "sources": {}})
            entry["labels"] += labels
            entry["steps"] += steps
            entry["sources"][source] = labels
        total = sum(m["labels"] for m in models.values())
        return {"total": total, "models": models, "store": self.store.kind}
