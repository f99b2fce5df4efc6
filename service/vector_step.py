"""``POST /v1/steps``: one step for each of many sessions, as few model calls as possible.

Holds :class:`VectorStep`. A vector environment sends one request per vector step with an
item per environment. The items are read from the store in one round trip, grouped by
model version, stepped in one (B, D) call per group, and written back in one round trip of
per-session check-and-sets (an ensemble's group steps with the members' std of each
reward, which its items answer and store). Each item fails alone: a bad observation (or
one the model cannot score), an unknown session or an out-of-order index becomes that
item's problem, and the others are answered.

Items the fast path cannot take (the same session twice in one request, or a session that
another request moved between the read and the write) are then stepped one by one through
the service's one-session step, in request order, so they see each other's effects.

An item whose step index advances the record the store holds a copy of
(:meth:`~spectator.service.session_store.SessionStore.peek`) is not read: the write's
check-and-set on ``t`` confirms the copy. Such an item that the checks refuse, or whose
copy was overtaken, is stepped again from the store's record (a second pass over those
items, or the one-by-one step for an overtaken one), so that it gets the answer it would
have had without the copy (a session Redis has expired is a 410 whatever its observation).

A vector step sees the session service only through :class:`SessionSteps`: the members of
:class:`~spectator.service.sessions.SessionService` (which makes one per request) it uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from hashlib import blake2b
from typing import Protocol

import numpy as np

from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.offload import in_thread, pace
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.session_record import SessionRecord, StepAnswer
from spectator.service.session_store import (
    SessionMissingError,
    SessionStore,
    StoreUnavailableError,
)

__all__ = ["SessionSteps", "VectorStep"]

_Item = tuple[str, int, Sequence[float]]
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

    def recordable(self, record: bool, t: int, x: F32) -> bytes | None: ...

    async def step(
        self, session_id: str, t: int, rows: Sequence[Sequence[float]]
    ) -> StepAnswer: ...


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
    """One ``POST /v1/steps`` request of at most ``max_items`` items; ``await run()`` gives an
    answer or problem per item."""

    def __init__(self, sessions: SessionSteps, items: Sequence[_Item], max_items: int) -> None:
        self.sessions = sessions
        self.items = items
        self.max_items = max_items
        self.results: list[StepAnswer | ProblemError | None] = [None] * len(items)
        self.later: list[int] = []
        self.copied: set[int] = set()  # items stepped from the store's copy of the record
        self.recheck: list[int] = []  # copied items refused: decided again from the store

    async def run(self) -> list[StepAnswer | ProblemError]:
        limit = self.max_items
        if len(self.items) > limit:
            raise ProblemError(
                "too-many-items",
                f"{len(self.items)} items in one request; the limit is {limit}: split the "
                "vector into several requests",
                limit=limit,
            )
        await self._step_items(self._first_occurrences(), copies=True)
        if self.recheck:
            again, self.recheck = sorted(self.recheck), []
            self.copied.clear()
            await self._step_items(again, copies=False)
        for i in sorted(self.later):  # in request order: a session's items in turn
            session_id, t, row = self.items[i]
            try:
                self.results[i] = await self.sessions.step(session_id, t, [row])
            except ProblemError as exc:
                self.results[i] = exc
        return [r if r is not None else self._lost(i) for i, r in enumerate(self.results)]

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
        # Every row's digest from one array: digest(x) of row k is the hash of its bytes.
        every = np.concatenate([x for _, _, x in observed])  # B,D
        rows = (every + np.float32(0.0)).tobytes()  # as digest(): -0.0 counts as 0.0
        width = len(rows) // len(observed)
        for k, (i, rec, x) in enumerate(observed):
            if not k & 15:
                pace()  # every 16 items: well within offload.PACE_S of work
            dig = blake2b(rows[k * width : (k + 1) * width], digest_size=8).digest()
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
