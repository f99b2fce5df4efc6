"""The session rules: :class:`SessionService` (create, step, vector step, close).

Step indices make retries safe (docs/guide/service.md, ``POST /v1/sessions/{id}/steps``). A
session's ``t`` is its next step index:

- a request at ``t`` advances the session by its n observations and answers rewards and
  hidden states for each (``t`` becomes ``t + n``), and for an ensemble's session the
  members' std of each reward;
- a request at the *previous* request's index, with the same observations (compared by a
  digest), is a retry: it gets the stored answer again, byte for byte, and changes nothing;
- anything else is a 409 that names the index the server expects.

Writes go through the store's check-and-set on ``t``; if another request (a retry arriving
at another worker) moved the session first, the request is re-evaluated from the new record
and usually turns out to be that retry.

All errors leave here as :class:`spectator.service.problem.ProblemError`, with a detail
that tells the client what to do (for an expired session: create a new one and replay
the episode).
"""

from __future__ import annotations

import logging
import math
import re
import secrets
import time
from collections.abc import Awaitable, Callable, Sequence

import numpy as np

from spectator.service.batcher import MicroBatcher
from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.offload import in_thread
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.session_record import (
    SessionRecord,
    StepAnswer,
    digest,
    pack_state,
    unpack_answer,
)
from spectator.service.session_store import (
    SessionBudgetError,
    SessionLimitError,
    SessionMissingError,
    SessionStore,
    StoreUnavailableError,
)
from spectator.service.settings import Settings
from spectator.service.vector_step import VectorAnswer, VectorStep

__all__ = ["SESSION_ID_PATTERN", "EndedSink", "SessionService", "StepAnswer", "new_session_id"]

log = logging.getLogger(__name__)

SESSION_ID_PATTERN = re.compile(r"[A-Za-z0-9_\-]{8,64}")
#: Session ids joined by commas, each one SESSION_ID_PATTERN takes (a comma is none of its
#: characters: with n - 1 commas in all, the n pieces are the n ids).
_JOINED_IDS = re.compile(r"[A-Za-z0-9_\-]{8,64}(?:,[A-Za-z0-9_\-]{8,64})*")
_ATTEMPTS = 4
#: Steps of one request stepped on the event loop; more go to the large-request thread.
_INLINE_STEPS = 32

#: Where recorded sessions go when they end (deleted or expired): each one's last record and
#: its recorded float32 observations. The label intake stores them as episodes.
EndedSink = Callable[[Sequence[tuple[SessionRecord, bytes]]], Awaitable[None]]


def new_session_id() -> str:
    """22 random URL-safe characters (128 bits) starting with a letter or digit, so that the
    id is also a valid ``episode_id`` (the episode a recorded session becomes)."""
    while True:
        session_id = secrets.token_urlsafe(16)
        if session_id[0].isalnum():
            return session_id


class SessionService:
    """Sessions over a :class:`SessionStore`, models from a :class:`ModelResolver`."""

    def __init__(
        self,
        settings: Settings,
        models: ModelResolver,
        store: SessionStore,
        metrics: Metrics,
        batcher: MicroBatcher | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.models = models
        self.store = store
        self.metrics = metrics
        self.batcher = batcher
        self.clock = clock
        self.ttl = settings.session_ttl_s
        #: Set by the app: where recorded sessions go when they end (None: nowhere).
        self.on_ended: EndedSink | None = None

    # -- store access with the service's errors ---------------------------------------------
    def missing(self, exc: SessionMissingError) -> ProblemError:
        if exc.expired:
            return ProblemError(
                "session-expired",
                f"session {exc.session_id} expired after {self.ttl:g} s without a request; "
                "create a new session (POST /v1/sessions) and replay this episode's "
                "observations from t = 0 in one steps call: the model is deterministic, so "
                "the hidden state is rebuilt exactly",
                session_id=exc.session_id,
            )
        return ProblemError(
            "session-not-found",
            f"no session {exc.session_id}: it was never created, was closed, or lived in the "
            "memory of a server that restarted; create a new session and replay the episode's "
            "observations from t = 0",
            session_id=exc.session_id,
        )

    @staticmethod
    def unavailable(exc: StoreUnavailableError) -> ProblemError:
        return ProblemError(
            "store-unavailable",
            f"the session store is unavailable ({exc}); retry shortly",
            headers={"Retry-After": "1"},
        )

    @staticmethod
    def budget_full(exc: SessionBudgetError) -> ProblemError:
        """The byte budget's 429 (a create's or a step's): what is full, what to do."""
        retry = max(1, math.ceil(exc.retry_after))
        return ProblemError(
            "session-limit",
            f"the session store holds its byte budget: {exc.used:,} of {exc.limit:,} bytes "
            "(SPECTATOR_MAX_SESSION_BYTES) are held by open sessions' records, stored answers "
            "and recorded observations. Nothing was changed: close finished episodes with "
            "DELETE /v1/sessions/{id} (a record: true session gives its observations back when "
            f"it ends), or retry this request in {retry} s, when the oldest idle session expires",
            headers={"Retry-After": str(retry)},
            limit_bytes=exc.limit,
            used_bytes=exc.used,
        )

    def check_id(self, session_id: str) -> None:
        if not SESSION_ID_PATTERN.fullmatch(session_id):
            raise self.missing(SessionMissingError(session_id[:80], expired=False))

    @staticmethod
    def valid_ids(session_ids: Sequence[str]) -> bool:
        """Whether :meth:`check_id` takes every one of ``session_ids`` (at least one), in
        one call over them all."""
        joined = ",".join(session_ids)
        return (
            joined.count(",") == len(session_ids) - 1 and _JOINED_IDS.fullmatch(joined) is not None
        )

    async def _get(self, session_id: str) -> SessionRecord:
        self.check_id(session_id)
        try:
            return await self.store.get(session_id)
        except SessionMissingError as exc:
            raise self.missing(exc) from None
        except StoreUnavailableError as exc:
            raise self.unavailable(exc) from None

    def recordable(self, record: bool, t: int, x: F32) -> bytes | None:
        """What a session at step ``t`` keeps of the observations x (n, D): all of them for
        a recorded session, up to ``max_label_steps`` steps in all (a label's limit); else
        nothing."""
        room = self.settings.max_label_steps - t
        if not record or room <= 0:
            return None
        return x[:room].tobytes()

    async def _advance(self, rec: SessionRecord, expected_t: int, x: F32) -> bool:
        try:
            return await self.store.advance(
                rec, expected_t, self.recordable(rec.record, expected_t, x)
            )
        except SessionMissingError as exc:
            raise self.missing(exc) from None
        except SessionBudgetError as exc:
            raise self.budget_full(exc) from None
        except StoreUnavailableError as exc:
            raise self.unavailable(exc) from None

    # -- create / read / close ----------------------------------------------------------------
    async def create(self, ref: str, version: int | None, record: bool) -> SessionRecord:
        served = await self.models.resolve(ref, version)
        now = self.clock()
        h, c, prev = served.stepper.initial_state(1)
        rec = SessionRecord(
            session_id=new_session_id(),
            model=served.name,
            version=served.version,
            hidden_size=served.hidden_size,
            t=0,
            state=pack_state(h[0], c[0], prev[0]),
            total=0.0,
            created_at=now,
            expires_at=now + self.ttl,
            record=record,
        )
        try:
            await self.store.create(rec)
        except SessionLimitError as exc:
            retry = max(1, math.ceil(exc.retry_after))
            raise ProblemError(
                "session-limit",
                f"the server holds its limit of {exc.limit} open sessions; close finished "
                "episodes with DELETE /v1/sessions/{id}, or retry in "
                f"{retry} s, when the oldest idle session expires",
                headers={"Retry-After": str(retry)},
                limit=exc.limit,
            ) from None
        except SessionBudgetError as exc:
            raise self.budget_full(exc) from None
        except StoreUnavailableError as exc:
            raise self.unavailable(exc) from None
        self.metrics.sessions_created.labels(served.name).inc()
        log.info("session %s created on %s", rec.session_id, served.ref)
        return rec

    async def get(self, session_id: str) -> SessionRecord:
        return await self._get(session_id)

    async def close(self, session_id: str) -> SessionRecord:
        """Ends a session; a recorded one goes to :attr:`on_ended` before this answers."""
        self.check_id(session_id)
        try:
            rec, recorded = await self.store.take(session_id)
        except SessionMissingError as exc:
            raise self.missing(exc) from None
        except StoreUnavailableError as exc:
            raise self.unavailable(exc) from None
        self.metrics.sessions_closed.labels("deleted").inc()
        log.info("session %s closed after %d steps, return %.6g", session_id, rec.t, rec.total)
        if rec.record and self.on_ended is not None:
            await self.on_ended([(rec, recorded)])
        return rec

    async def sweep(self) -> int:
        """Drops expired sessions; the recorded ones among them go to :attr:`on_ended`.
        Returns how many expired."""
        expired = await self.store.sweep()
        ended = await self.store.ended()
        self.metrics.session_bytes.set(await self.store.used_bytes())
        if ended and self.on_ended is not None:
            await self.on_ended(ended)
        return expired

    async def recorded(self, session_id: str) -> F32:
        """A recorded session's observations (t, D); at most ``max_label_steps`` of them."""
        rec = await self._get(session_id)
        served = await self.models.pinned(rec.model, rec.version)
        raw = await self.store.recorded(session_id)
        return np.frombuffer(raw, np.float32).reshape(-1, served.obs_dim)

    # -- stepping ---------------------------------------------------------------------------
    def replay_or_check(self, rec: SessionRecord, t: int, dig: bytes) -> StepAnswer | None:
        """None if ``t`` advances the session; the stored answer for a retry; else a 409."""
        if t == rec.t:
            return None
        if t == rec.last_t:
            if dig != rec.last_digest:
                raise ProblemError(
                    "step-conflict",
                    f"session {rec.session_id} already took step t = {t} with other "
                    f"observations; a retry must repeat the same observations, and the next "
                    f"step is t = {rec.t}",
                    expected_t=rec.t,
                )
            self.metrics.replays.inc()
            rewards, hidden, std = unpack_answer(rec.last_answer, rec.hidden_size, rec.answer_std)
            # The record's state is the one the last request left: its c is the retry's.
            return StepAnswer(rewards, hidden, rec.cell().copy(), rec.t, True, std)
        retry = f"; t = {rec.last_t} repeats the last request" if rec.last_t >= 0 else ""
        raise ProblemError(
            "step-out-of-order",
            f"session {rec.session_id} is at step t = {rec.t}, got t = {t}: send t = {rec.t} "
            f"to advance{retry}. A client that lost count can replay the episode into a new "
            "session",
            expected_t=rec.t,
        )

    def advanced(
        self,
        rec: SessionRecord,
        n: int,
        dig: bytes,
        reward_sum: float,
        state: bytes,
        answer: bytes,
        answer_std: bool = False,
    ) -> SessionRecord:
        """``rec`` after n more steps: packed state and answer, Σ rewards of the n steps;
        ``answer_std``: the answer holds each reward's std too (an ensemble's)."""
        return SessionRecord(
            session_id=rec.session_id,
            model=rec.model,
            version=rec.version,
            hidden_size=rec.hidden_size,
            t=rec.t + n,
            state=state,
            total=rec.total + reward_sum,
            created_at=rec.created_at,
            expires_at=self.clock() + self.ttl,
            record=rec.record,
            last_t=rec.t,
            last_digest=dig,
            last_answer=answer,
            answer_std=answer_std,
        )

    def advanced_rows(
        self,
        recs: Sequence[SessionRecord],
        digests: Sequence[bytes],
        rewards: Sequence[float],
        states: bytes,
        answers: bytes,
        answer_std: bool,
    ) -> list[SessionRecord]:
        """Each of ``recs`` after one more step, as :meth:`advanced` makes it: record k with
        the digest ``digests[k]``, the reward ``rewards[k]``, and row k of ``states`` and of
        ``answers`` (packed rows of equal widths, one per record). One clock reading for
        them all: a vector step's sessions were all touched by the one request."""
        n = len(recs)
        state_width, answer_width = len(states) // n, len(answers) // n
        expires_at = self.clock() + self.ttl
        return [
            SessionRecord(
                rec.session_id,
                rec.model,
                rec.version,
                rec.hidden_size,
                rec.t + 1,
                states[k * state_width : (k + 1) * state_width],
                rec.total + rewards[k],
                rec.created_at,
                expires_at,
                rec.record,
                rec.t,
                digests[k],
                answers[k * answer_width : (k + 1) * answer_width],
                answer_std,
            )
            for k, rec in enumerate(recs)
        ]

    def _check_steps(self, n: int) -> None:
        if n == 0:
            raise ProblemError(
                "invalid-request", "observations is empty: send at least one observation"
            )
        limit = self.settings.max_steps_per_request
        if n > limit:
            raise ProblemError(
                "too-many-steps",
                f"{n} observations in one request; the limit is {limit}: split them into "
                f"consecutive requests of at most {limit} (t advances by each request's count)",
                limit=limit,
            )

    async def step(self, session_id: str, t: int, rows: Sequence[Sequence[float]]) -> StepAnswer:
        """Steps one session through ``rows`` (n observations) starting at index ``t``.

        A first attempt takes the record from :meth:`SessionStore.peek` when the store holds
        one that ``t`` advances (the Redis store's copy of what this process last wrote: the
        step is then one script call, whose check-and-set on ``t`` confirms the copy). Should
        that attempt end any other way than with an answer (the copy was overtaken, or
        anything is refused), the request is decided from records read from the store, as if
        there had been no copy: the same answer and the same errors, in the same order."""
        self._check_steps(len(rows))
        self.check_id(session_id)
        parsed: list[tuple[F32, bytes]] = []  # the observations (n, D) and their digest
        cached = self.store.peek(session_id)
        if cached is not None and cached.t == t:
            try:
                answer = await self._attempt(cached, t, rows, parsed)
            except ProblemError:
                answer = None
            if answer is not None:
                return answer
        for _ in range(_ATTEMPTS):
            answer = await self._attempt(await self._get(session_id), t, rows, parsed)
            if answer is not None:
                return answer
        raise ProblemError(
            "session-busy",
            f"session {session_id} kept changing while this request ran (concurrent requests "
            "on one session); send one request at a time per session",
        )

    async def _attempt(
        self,
        rec: SessionRecord,
        t: int,
        rows: Sequence[Sequence[float]],
        parsed: list[tuple[F32, bytes]],
    ) -> StepAnswer | None:
        """One try at answering from ``rec``: the answer, or None when the check-and-set
        found that the session had moved on. ``parsed`` keeps the checked observations
        between tries (a session's model, so what they check against, never changes)."""
        served = await self.models.pinned(rec.model, rec.version)
        if not parsed:
            x = served.observations(rows)
            parsed.append((x, digest(x)))
        x, dig = parsed[0]
        answer = self.replay_or_check(rec, t, dig)
        if answer is not None:
            return answer
        new, result = await self._stepped(served, rec, x, dig)
        if not await self._advance(new, rec.t, x):
            return None
        self.metrics.child(self.metrics.steps, rec.model).inc(x.shape[0])
        log.debug("session %s stepped t=%d..%d", rec.session_id, rec.t, new.t - 1)
        return result

    async def _stepped(
        self, served: ServedModel, rec: SessionRecord, x: F32, dig: bytes
    ) -> tuple[SessionRecord, StepAnswer]:
        """``rec`` stepped through x (n, D): the record to write and the answer, or the 422
        of an observation the model cannot score."""
        n = x.shape[0]
        h, c, prev = rec.arrays()
        std: F32 | None = None  # the members' std of each reward: an ensemble's only
        if n == 1 and self.batcher is not None:
            if served.ensemble:
                rewards, std, h, c, prev = await self.batcher.step_with_std(served, x, h, c, prev)
            else:
                rewards, h, c, prev = await self.batcher.step(served, x, h, c, prev)
            hidden = h
        elif n == 1:
            rewards, std, h, c, prev = served.step_with_std(x, h, c, prev)
            hidden = h
        elif n > _INLINE_STEPS:
            # ~40 µs a step: a long request off the event loop (the store stays on it)
            rewards, std, hidden, h, c, prev = await in_thread(served.step_many, x, h, c, prev)
        else:
            rewards, std, hidden, h, c, prev = served.step_many(x, h, c, prev)
        # The packed state (h, c, prev) and answer (rewards, hidden[, std]) as pack_state and
        # pack_answer pack them, in one array; every value finite, or the request is refused
        # (a float64 sum of float32 values cannot overflow, and carries any NaN or inf
        # through: for one step, Python's sum of its few values, cheaper than numpy's).
        parts = [h[0], c[0], prev[:1], rewards, hidden.ravel()]
        if std is not None:
            parts.append(std)
        flat = np.concatenate(parts)
        if n == 1:
            values = flat.tolist()
            finite = math.isfinite(sum(values))
        else:
            finite = math.isfinite(np.add.reduce(flat, dtype=np.float64))
        if not finite:
            checked = (rewards, hidden) if std is None else (rewards, hidden, std)
            rows_finite = served.finite_rows(*checked)
            first = int(np.argmin(rows_finite)) if not rows_finite.all() else n - 1
            raise served.out_of_range(f"observations[{first}]")
        width = 2 * rec.hidden_size + 1
        total = values[width] if n == 1 else float(rewards.sum(dtype=np.float64))
        raw = flat.tobytes()
        state, packed = raw[: 4 * width], raw[4 * width :]
        new = self.advanced(rec, n, dig, total, state, packed, std is not None)
        return new, StepAnswer(rewards, hidden, c[0], new.t, reward_std=std)

    async def step_vector(
        self,
        session_ids: Sequence[str],
        ts: Sequence[int],
        rows: Sequence[Sequence[float]],
        *,
        one_pass: bool = True,
    ) -> VectorAnswer:
        """One step for each of many sessions, item k being session ``session_ids[k]`` at
        index ``ts[k]`` with observation ``rows[k]``; errors are per item. ``one_pass``
        False: the item by item path alone (tests compare the two)."""
        limit = self.settings.max_items_per_request
        step = VectorStep(self, session_ids, ts, rows, limit, one_pass=one_pass)
        return await step.run()
