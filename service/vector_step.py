"""``POST /v1/steps``: one step for each of many sessions, as few model calls as possible.

Holds :class:`VectorStep` and what it answers, :class:`VectorAnswer`. A vector environment
sends one request per vector step with an item per environment. The items are read from the
store in one round trip, grouped by model version, stepped in one (B, D) call per group, and
written back in one round trip of per-session check-and-sets (an ensemble's group steps with
the members' std of each reward, which its items answer and store). Each item fails alone: a
bad observation (or one the model cannot score), an unknown session or an out-of-order index
becomes that item's problem, and the others are answered.

Items the fast path cannot take (the same session twice in one request, or a session that
another request moved between the read and the write) are then stepped one by one through
the service's one-session step, in request order, so they see each other's effects.

An item whose step index advances the record the store holds a copy of
(:meth:`~spectator.service.session_store.SessionStore.peek`) is not read: the write's
check-and-set on ``t`` confirms the copy. Such an item that the checks refuse, or whose
copy was overtaken, is stepped again from the store's record (a second pass over those
items, or the one-by-one step for an overtaken one), so that it gets the answer it would
have had without the copy (a session Redis has expired is a 410 whatever its observation).

The common request, every item a different session of one model version whose copy of the
record its ``t`` advances, with observations the model takes, is first tried in one pass
(:meth:`VectorStep.run`): the copies read in one call, the digests, records and packed
answers made from whole arrays, one model call and one ``advance_many``, and the answers left
as arrays (:class:`SteppedRows`) for the response to write row by row, with no object per
item. Should anything in that request need a decision (an unknown id, a repeated session, a
retry, an index out of order, a bad observation, a model that is gone, an answer that is not
finite), the pass stops before it writes, and the request is stepped as above: the same
answers and the same errors, in the same order, as if the pass had not been tried.

A vector step sees the session service only through :class:`SessionSteps`: the members of
:class:`~spectator.service.sessions.SessionService` (which makes one per request) it uses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain
from typing import Protocol

import numpy as np

from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.offload import in_thread, pace
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.session_record import SessionRecord, StepAnswer, row_digests
from spectator.service.session_store import (
    SessionMissingError,
    SessionStore,
    StoreUnavailableError,
)

__all__ = ["SessionSteps", "SteppedRows", "VectorAnswer", "VectorStep"]

_Item = tuple[str, int, Sequence[float]]
#: Items of one request stepped in the one pass on the event loop; more do its maths in the
#: large-request thread (spectator.service.offload). About 4 µs an item.
_PASS_INLINE_ITEMS = 256
#: Rows between two of pace()'s turns in the one pass's loops.
_PASS_CHUNK = 64
#: What a group's preparation leaves for the store's write: the advancing items (index,
#: record, observation, digest), their new records and recorded observations, rewards, h, c
#: and the rewards' std (an ensemble's; None for a single model).
_Prepared = tuple[
    list[tuple[int, SessionRecord, F32, bytes]],
    list[SessionRecord],
    list[bytes | None],
    F32,
    F32,
    F32,
    F32 | None,
]
#: Items of one model version prepared on the event loop; more go to the large-request
#: thread (spectator.service.offload).
_INLINE_ITEMS = 64


class SessionSteps(Protocol):
    """What a vector step needs of the session service: the store, models and metrics, the
    step-index rules (id check, retry or conflict, the advanced record, what is recorded),
    the service's errors, and the one-session step for the items the fast path leaves."""

    @property
    def store(self) -> SessionStore: ...

    @property
    def models(self) -> ModelResolver: ...

    @property
    def metrics(self) -> Metrics: ...

    def check_id(self, session_id: str) -> None: ...

    def valid_ids(self, session_ids: Sequence[str]) -> bool: ...

    def missing(self, exc: SessionMissingError) -> ProblemError: ...

    def unavailable(self, exc: StoreUnavailableError) -> ProblemError: ...

    def replay_or_check(self, rec: SessionRecord, t: int, dig: bytes) -> StepAnswer | None: ...

    def advanced(
        self,
        rec: SessionRecord,
        n: int,
        dig: bytes,
        reward_sum: float,
        state: bytes,
        answer: bytes,
        answer_std: bool = False,
    ) -> SessionRecord: ...

    def advanced_rows(
        self,
        recs: Sequence[SessionRecord],
        digests: Sequence[bytes],
        rewards: Sequence[float],
        states: bytes,
        answers: bytes,
        answer_std: bool,
    ) -> list[SessionRecord]: ...

    def recordable(self, record: bool, t: int, x: F32) -> bytes | None: ...

    async def step(
        self, session_id: str, t: int, rows: Sequence[Sequence[float]]
    ) -> StepAnswer: ...


@dataclass(slots=True)
class SteppedRows:
    """The answers of a request's one pass, as arrays: row k is item k's (the pass steps
    every item of the request, in order) unless :attr:`VectorAnswer.results` holds
    another answer for it. rewards (B,), hidden and cell (B, H) after the step, each item's
    next ``t``, and for an ensemble's sessions the members' std of each reward (B,)."""

    rewards: F32
    hidden: F32
    cell: F32
    t: list[int]
    reward_std: F32 | None = None


@dataclass(slots=True)
class VectorAnswer:
    """What a vector step answers: per item a :class:`StepAnswer` or the item's problem in
    ``results``, or None there for an item whose answer is its row of ``rows``."""

    results: list[StepAnswer | ProblemError | None]
    rows: SteppedRows | None = None

    def answers(self) -> list[StepAnswer | ProblemError]:
        """Every item's answer (the rows' made into :class:`StepAnswer` s) or problem."""
        rows = self.rows
        out: list[StepAnswer | ProblemError] = []
        for k, result in enumerate(self.results):
            if result is not None:
                out.append(result)
                continue
            assert rows is not None
            std = None if rows.reward_std is None else rows.reward_std[k : k + 1]
            out.append(
                StepAnswer(
                    rows.rewards[k : k + 1],
                    rows.hidden[k : k + 1],
                    rows.cell[k],
                    rows.t[k],
                    reward_std=std,
                )
            )
        return out


#: What the one pass's maths leaves for the store's write: the new records, the recorded
#: observations, the answers' rows.
_Passed = tuple[list[SessionRecord], list[bytes | None], SteppedRows]


class _Group:
    """The items of one model version in this request."""

    def __init__(self, served: ServedModel) -> None:
        self.served = served
        self.index: list[int] = []
        self.recs: list[SessionRecord] = []
        self.rows: list[Sequence[float]] = []

    def add(self, i: int, rec: SessionRecord, row: Sequence[float]) -> None:
        self.index.append(i)
        self.recs.append(rec)
        self.rows.append(row)


class VectorStep:
    """One ``POST /v1/steps`` request of at most ``max_items`` items, given as columns (each
    item's session id, step index and observation); ``await run()`` gives an answer or
    problem per item."""

    def __init__(
        self,
        sessions: SessionSteps,
        session_ids: Sequence[str],
        ts: Sequence[int],
        rows: Sequence[Sequence[float]],
        max_items: int,
        *,
        one_pass: bool = True,
    ) -> None:
        self.sessions = sessions
        self.session_ids = session_ids
        self.ts = ts
        self.rows = rows
        self.items: Sequence[_Item] = ()  # (session id, t, observation): the item by item path
        self.max_items = max_items
        self.one_pass = one_pass  # False: item by item only (tests compare the two)
        self.results: list[StepAnswer | ProblemError | None] = [None] * len(session_ids)
        self.later: list[int] = []
        self.copied: set[int] = set()  # items stepped from the store's copy of the record
        self.recheck: list[int] = []  # copied items refused: decided again from the store

    async def run(self) -> VectorAnswer:
        limit = self.max_items
        n = len(self.session_ids)
        if n > limit:
            raise ProblemError(
                "too-many-items",
                f"{n} items in one request; the limit is {limit}: split the "
                "vector into several requests",
                limit=limit,
            )
        rows = await self._one_pass() if self.one_pass else None
        if rows is None:
            self.items = list(zip(self.session_ids, self.ts, self.rows, strict=True))
            await self._step_items(self._first_occurrences(), copies=True)
            if self.recheck:
                again, self.recheck = sorted(self.recheck), []
                self.copied.clear()
                await self._step_items(again, copies=False)
        for i in sorted(self.later):  # in request order: a session's items in turn
            try:
                self.results[i] = await self.sessions.step(
                    self.session_ids[i], self.ts[i], [self.rows[i]]
                )
            except ProblemError as exc:
                self.results[i] = exc
        if rows is not None:
            return VectorAnswer(self.results, rows)
        return VectorAnswer(
            [r if r is not None else self._lost(i) for i, r in enumerate(self.results)]
        )

    # -- the one pass -----------------------------------------------------------------------
    async def _one_pass(self) -> SteppedRows | None:
        """The request stepped in one pass (see the module docstring), or None, having
        changed nothing, when an item needs a decision of its own."""
        session_ids, ts = self.session_ids, self.ts
        n = len(session_ids)
        if not n or len(set(session_ids)) != n or not self.sessions.valid_ids(session_ids):
            return None
        store = self.sessions.store
        recs = store.peek_many(session_ids)
        first = recs[0]
        if first is None:
            return None
        model, version = first.model, first.version
        for rec, t in zip(recs, ts, strict=True):
            if rec is None or rec.t != t or rec.version != version or rec.model != model:
                return None
        advancing: list[SessionRecord] = recs  # type: ignore[assignment]  # none is None
        try:
            served = await self.sessions.models.pinned(model, version)
        except ProblemError:
            return None
        if n > _PASS_INLINE_ITEMS:
            passed = await in_thread(self._pass_maths, served, advancing)
        else:
            passed = self._pass_maths(served, advancing)
        if passed is None:
            return None
        new, observations, rows = passed
        metrics = self.sessions.metrics
        metrics.child(metrics.batch_size, "vector").observe(n)
        try:
            done = await store.advance_many(new, ts, observations)
        except StoreUnavailableError as exc:
            raise self.sessions.unavailable(exc) from None
        stepped = n
        if done.count(True) != n:  # (True is the only answer equal to True)
            for i, ok in enumerate(done):
                if ok is True:
                    continue
                stepped -= 1
                if isinstance(ok, SessionMissingError):
                    self.results[i] = self.sessions.missing(ok)
                else:  # moved on (or the byte budget's): stepped alone, after the others
                    self.later.append(i)
        metrics.child(metrics.steps, served.name).inc(stepped)
        return rows

    def _pass_maths(self, served: ServedModel, recs: list[SessionRecord]) -> _Passed | None:
        """The one pass's checks and maths, between the store's read and its write: the
        new records, recorded observations and answers, or None for the item by item path."""
        n, d = len(recs), served.obs_dim
        if set(map(len, self.rows)) != {d}:
            return None
        with np.errstate(over="ignore", invalid="ignore"):
            try:  # what np.asarray(rows, np.float32) gives, without its look at the nesting
                x = np.fromiter(chain.from_iterable(self.rows), np.float32, n * d)
            except (ValueError, TypeError, OverflowError):
                return None
        x = x.reshape(n, d)  # B,D
        if not np.isfinite(x).all():
            return None
        pace()
        hs = served.hidden_size
        state = np.frombuffer(b"".join([rec.state for rec in recs]), np.float32)
        state = state.reshape(n, 2 * hs + 1)
        h, c, prev = state[:, :hs], state[:, hs : 2 * hs], state[:, 2 * hs]
        std: F32 | None = None  # the members' std of each reward: an ensemble's only
        if served.ensemble:
            rewards, std, h, c, prev = served.step_with_std(x, h, c, prev)  # B,D → B
            assert std is not None
        else:
            rewards, h, c, prev = served.step(x, h, c, prev)  # B,D → B
        pace()
        # Row k of each: item k's packed state (h, c, prev) and packed answer (reward, h[,
        # std]), as pack_state and pack_answer pack them, and its digest's input (as digest():
        # -0.0 counts as 0.0).
        state = np.concatenate([h, c, prev[:, None]], axis=1)  # B,2H+1
        columns = [rewards[:, None], h] if std is None else [rewards[:, None], h, std[:, None]]
        answer = np.concatenate(columns, axis=1)  # B,1+H (B,2+H with the std)
        # Every value finite, or the item by item path decides (a float64 sum of float32
        # values cannot overflow, and carries any NaN or inf through).
        if not math.isfinite(state.sum(dtype=np.float64) + answer.sum(dtype=np.float64)):
            return None
        states, answers = state.tobytes(), answer.tobytes()
        rows = (x + np.float32(0.0)).tobytes()  # as digest(): -0.0 counts as 0.0
        width = len(rows) // n
        digests: list[bytes] = []
        for start in range(0, n, _PASS_CHUNK):
            pace()
            stop = min(start + _PASS_CHUNK, n)
            digests += row_digests(rows[start * width : stop * width], stop - start)
        new = self.sessions.advanced_rows(
            recs, digests, rewards.tolist(), states, answers, std is not None
        )
        observations: list[bytes | None] = [None] * n
        for k, rec in enumerate(recs):
            if rec.record:
                observations[k] = self.sessions.recordable(True, rec.t, x[k : k + 1])
        next_t = [rec.t + 1 for rec in recs]
        return new, observations, SteppedRows(rewards, h, c, next_t, std)

    def _first_occurrences(self) -> list[int]:
        seen: set[str] = set()
        first: list[int] = []
        for i, (session_id, _, _) in enumerate(self.items):
            try:
                self.sessions.check_id(session_id)
            except ProblemError as exc:
                self.results[i] = exc
                continue
            if session_id in seen:
                self.later.append(i)
            else:
                seen.add(session_id)
                first.append(i)
        return first

    async def _step_items(self, first: list[int], *, copies: bool) -> None:
        """Items ``first`` (one per session) read, grouped and stepped; ``copies``: from the
        store's copies of their records where those advance."""
        groups = await self._read_and_group(first, copies)
        for group in groups.values():
            await self._step_group(group)

    def _refuse(self, i: int, problem: ProblemError) -> None:
        """Item i's answer is ``problem``; or, if it was stepped from a copy, it is decided
        again from the store's record (:meth:`run`'s second pass)."""
        if i in self.copied:
            self.recheck.append(i)
        else:
            self.results[i] = problem

    async def _read_and_group(self, first: list[int], copies: bool) -> dict[int, _Group]:
        store = self.sessions.store
        recs: list[SessionRecord | SessionMissingError | None] = []
        unread: list[int] = []  # positions in `first` of the items read from the store
        for k, i in enumerate(first):
            session_id, t, _ = self.items[i]
            copy = store.peek(session_id) if copies else None
            if copy is not None and copy.t == t:
                self.copied.add(i)
                recs.append(copy)
            else:
                unread.append(k)
                recs.append(None)
        if unread:
            try:
                read = await store.get_many([self.items[first[k]][0] for k in unread])
            except StoreUnavailableError as exc:
                raise self.sessions.unavailable(exc) from None
            for k, got in zip(unread, read, strict=True):
                recs[k] = got
        groups: dict[int, _Group] = {}
        served_of: dict[tuple[str, int], ServedModel] = {}
        for i, rec in zip(first, recs, strict=True):
            assert rec is not None
            if isinstance(rec, SessionMissingError):
                self.results[i] = self.sessions.missing(rec)
                continue
            served = served_of.get((rec.model, rec.version))
            if served is None:
                try:
                    served = await self.sessions.models.pinned(rec.model, rec.version)
                except ProblemError as exc:
                    self._refuse(i, exc)
                    continue
                served_of[(rec.model, rec.version)] = served
            group = groups.get(id(served))
            if group is None:
                group = groups[id(served)] = _Group(served)
            group.add(i, rec, self.items[i][2])
        return groups

    def _observations(self, group: _Group) -> list[tuple[int, SessionRecord, F32]]:
        """Each item's observation (1, D), checked; one array call when all are fine."""
        served = group.served
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                x = np.asarray(group.rows, dtype=np.float32)  # B,D
            except (ValueError, TypeError):
                x = np.empty((0, 0), np.float32)
        if x.shape == (len(group.rows), served.obs_dim) and np.isfinite(x).all():
            pairs = zip(group.index, group.recs, strict=True)
            return [(i, r, x[k : k + 1]) for k, (i, r) in enumerate(pairs)]
        checked = []
        for i, rec, row in zip(group.index, group.recs, group.rows, strict=True):
            try:
                checked.append((i, rec, served.observation(row, f"items[{i}].observation")))
            except ProblemError as exc:
                self._refuse(i, exc)
        return checked

    async def _step_group(self, group: _Group) -> None:
        # The group's checks and maths, between the store's read and its write: in the
        # large-request thread for a long vector (the store stays on the event loop).
        if len(group.index) > _INLINE_ITEMS:
            prepared = await in_thread(self._prepare, group)
        else:
            prepared = self._prepare(group)
        if prepared is None:
            return
        advancing, new, observations, rewards, h, c, std = prepared
        metrics = self.sessions.metrics
        try:
            done = await self.sessions.store.advance_many(
                new, [a[1].t for a in advancing], observations
            )
        except StoreUnavailableError as exc:
            raise self.sessions.unavailable(exc) from None
        stepped = 0
        for k, ((i, _, _, _), ok) in enumerate(zip(advancing, done, strict=True)):
            if isinstance(ok, SessionMissingError):
                self.results[i] = self.sessions.missing(ok)
            elif ok:
                self.results[i] = StepAnswer(
                    rewards[k : k + 1],
                    h[k : k + 1],
                    c[k],
                    new[k].t,
                    reward_std=None if std is None else std[k : k + 1],
                )
                stepped += 1
            else:
                self.later.append(i)
        metrics.child(metrics.steps, group.served.name).inc(stepped)

    def _prepare(self, group: _Group) -> _Prepared | None:
        """The group's observations checked, retries answered and the advancing sessions
        stepped: what to write back, or None when nothing advances."""
        advancing: list[tuple[int, SessionRecord, F32, bytes]] = []
        observed = self._observations(group)
        if not observed:
            return None
        # Every row's digest from one array: digest(x) of row k, as row_digests makes it.
        every = np.concatenate([x for _, _, x in observed])  # B,D
        rows = (every + np.float32(0.0)).tobytes()  # as digest(): -0.0 counts as 0.0
        digests = row_digests(rows, len(observed))
        for k, (i, rec, x) in enumerate(observed):
            if not k & 15:
                pace()  # every 16 items: well within offload.PACE_S of work
            dig = digests[k]
            try:
                answer = self.sessions.replay_or_check(rec, self.items[i][1], dig)
            except ProblemError as exc:
                self.results[i] = exc
                continue
            if answer is not None:
                self.results[i] = answer
            else:
                advancing.append((i, rec, x, dig))
        if not advancing:
            return None
        hs = group.served.hidden_size
        x = every if len(advancing) == len(observed) else np.concatenate([a[2] for a in advancing])
        state = np.frombuffer(b"".join([a[1].state for a in advancing]), np.float32)
        state = state.reshape(len(advancing), -1)  # B,2H+1
        h, c, prev = state[:, :hs], state[:, hs : 2 * hs], state[:, 2 * hs]
        served = group.served
        std: F32 | None = None  # the members' std of each reward: an ensemble's only
        checked: tuple[F32, ...]
        if served.ensemble:
            rewards, std, h, c, prev = served.step_with_std(x, h, c, prev)  # B,D → B
            assert std is not None
            checked = (rewards, h, c, prev, std)
        else:
            rewards, h, c, prev = served.step(x, h, c, prev)  # B,D → B
            checked = (rewards, h, c, prev)
        if not served.all_finite(*checked):
            finite = served.finite_rows(*checked)
            for row in np.flatnonzero(~finite):
                item = advancing[int(row)][0]
                self._refuse(item, served.out_of_range(f"items[{item}].observation"))
            advancing = [a for a, ok in zip(advancing, finite, strict=True) if ok]
            rewards, h, c, prev = rewards[finite], h[finite], c[finite], prev[finite]
            std = None if std is None else std[finite]
            if not advancing:
                return None
        metrics = self.sessions.metrics
        metrics.child(metrics.batch_size, "vector").observe(len(advancing))
        states = np.concatenate([h, c, prev[:, None]], axis=1)  # B,2H+1: packed state rows
        # B,1+H (B,2+H with the std): packed answer rows, as pack_answer packs one step
        columns = [rewards[:, None], h] if std is None else [rewards[:, None], h, std[:, None]]
        answers = np.concatenate(columns, axis=1)
        reward_list = rewards.tolist()
        with_std = std is not None
        new = [
            self.sessions.advanced(
                rec, 1, dig, reward_list[k], states[k].tobytes(), answers[k].tobytes(), with_std
            )
            for k, (_, rec, _, dig) in enumerate(advancing)
        ]
        observations = [self.sessions.recordable(a[1].record, a[1].t, a[2]) for a in advancing]
        return advancing, new, observations, rewards, h, c, std

    def _lost(self, i: int) -> ProblemError:
        return ProblemError("internal-error", f"items[{i}] was not processed")
