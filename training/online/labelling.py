"""One labelling round of the loop: ask ``GET /v1/queries``, let the labeller answer, store
the labels; every step written to the loop's state first (:mod:`~spectator.training.online.state`).

A round (:meth:`LabelRounds.run`):

1. sends the labels answered but not stored yet (a restart's leftovers);
2. takes the proposals asked but not answered yet (a restart's leftovers), and, while the
   budget allows, up to ``labels_per_round`` new proposals of ``GET /v1/queries`` that were
   never asked (a proposal's id: ``return:<episode>``, ``rating:<episode>`` or
   ``preference:<a>:<b>``), with their episodes' observations read from the label store;
3. writes them as *asked*, has the labeller answer, writes the answers as *answered*;
4. stores them (``POST /v1/labels``, ``/v1/preferences`` with a ``preference_id`` made from
   the pair, ``/v1/ratings``: each idempotent, so a resend after a crash stores once) and
   writes them as *sent*.

A labeller that does not answer
(:class:`~spectator.training.online.labellers.LabellerUnavailableError`) leaves its proposals
asked, for the next round. With people (a passive labeller) a round only
counts the task's labels of the kind in the store, from the loop's first start on.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from spectator.client import Conflict, LabelConflict, RewardClient, TransportError
from spectator.training.online.labellers import (
    Kind,
    Labeller,
    LabellerUnavailableError,
    OracleLabeller,
    Query,
)
from spectator.training.online.state import LoopState

__all__ = ["LabelRounds", "RoundResult", "preference_id"]

log = logging.getLogger(__name__)


def preference_id(a: str, b: str) -> str:
    """The id a loop's preference of ``a`` over ``b`` is stored under (the same pair, the
    same id: a resend stores once)."""
    return "loop-" + hashlib.sha256(f"{a}\0{b}".encode()).hexdigest()[:40]


@dataclass(frozen=True)
class RoundResult:
    asked: int
    answered: int
    declined: int
    sent: int
    unavailable: str | None = None


class LabelRounds:
    """The labelling rounds of one loop (module docstring)."""

    def __init__(
        self,
        *,
        client: RewardClient,
        labeller: Labeller,
        state: LoopState,
        save: Callable[[], None],
        task: str,
        kind: Kind,
        label_store: str,
        budget: int,
        per_round: int,
        strategy: str,
        query_model: str | None,
        seed: int,
    ) -> None:
        self.client = client
        self.labeller = labeller
        self.state = state
        self.save = save
        self.task = task
        self.kind = kind
        self.label_store = label_store
        self.budget = budget
        self.per_round = per_round
        self.strategy = strategy
        self.query_model = query_model
        self.seed = seed

    # -- people ------------------------------------------------------------------------------
    def stored_labels(self) -> int:
        """The task's labels of the kind in the store (people count from these)."""
        counts = self.client.task(self.task).get("labels", {})
        return int(counts.get(self.kind, 0))

    def used(self) -> int:
        if self.labeller.passive:
            base = self.state.people_base or 0
            return max(0, self.stored_labels() - base)
        return self.state.labels_used

    # -- a round -------------------------------------------------------------------------------
    def run(self) -> RoundResult:
        if self.labeller.passive:
            return RoundResult(0, 0, 0, 0)
        self.state.rounds += 1
        sent = self.send_answered()
        pending = dict(self.state.asked)
        room = self.budget - self.state.labels_used - len(self.state.answered) - len(pending)
        if room > 0:
            pending.update(self._ask(min(self.per_round, room)))
        if not pending:
            return RoundResult(0, 0, 0, sent)
        queries = self._queries(pending)
        try:
            answers = self.labeller.answer(queries)
        except LabellerUnavailableError as exc:
            return RoundResult(len(queries), 0, 0, sent, unavailable=str(exc))
        if len(answers) != len(queries):
            raise RuntimeError(
                f"the labeller answered {len(answers)} of {len(queries)} queries: it must "
                "answer each (None to decline)"
            )
        declined = 0
        for q, answer in zip(queries, answers, strict=True):
            asked = self.state.asked.pop(q.query_id)
            if answer is None:
                self.state.skipped.append(q.query_id)
                declined += 1
            else:
                self.state.answered[q.query_id] = {**asked, "label": answer}
        self.save()
        sent += self.send_answered()
        return RoundResult(len(queries), len(queries) - declined, declined, sent)

    def _ask(self, n: int) -> dict[str, dict[str, Any]]:
        seed = int.from_bytes(
            hashlib.sha256(f"{self.seed}:{self.state.rounds}".encode()).digest()[:6]
        )
        try:
            result = self.client.queries(
                # proposals asked already but not labelled yet come back: ask for more
                self.task, self.kind, min(100, n + len(self.state.asked) + len(self.state.answered)
                + len(self.state.skipped)), strategy=self.strategy,
                model=self.query_model, seed=seed,
            )  # fmt: skip
        except Conflict as exc:
            raise RuntimeError(
                f"GET /v1/queries with strategy {self.strategy}: {exc}; serve an ensemble of "
                f"task {self.task!r} (spectator models ensemble) or use --strategy random"
            ) from None
        fresh: dict[str, dict[str, Any]] = {}
        for item in result.items:
            episodes = [item.a, item.b] if self.kind == "preference" else [item.episode_id]  # type: ignore[union-attr]
            query_id = f"{self.kind}:{':'.join(episodes)}"
            if self.state.seen(query_id) or query_id in fresh:
                continue
            fresh[query_id] = {"kind": self.kind, "episodes": episodes, "round": self.state.rounds}
            if len(fresh) >= n:
                break
        if fresh:
            self.state.asked.update(fresh)
            self.save()
        return fresh

    def _queries(self, pending: dict[str, dict[str, Any]]) -> list[Query]:
        from spectator.labelstore import make_reader_engine, read_task_episodes

        wanted = {e for p in pending.values() for e in p["episodes"]}
        engine = make_reader_engine(self.label_store)
        try:
            found = read_task_episodes(engine, self.task, wanted)
        finally:
            engine.dispose()
        missing = sorted(wanted - set(found))
        if missing:
            raise RuntimeError(
                f"GET /v1/queries proposed episodes {missing[:3]} that are not in the label "
                f"store {self.label_store}: point --labels at the server's own store"
            )
        queries = [
            Query(
                query_id=qid,
                kind=self.kind,
                task=self.task,
                episode_ids=tuple(p["episodes"]),
                observations=tuple(found[e] for e in p["episodes"]),
            )
            for qid, p in pending.items()
        ]
        if self.kind == "rating" and isinstance(self.labeller, OracleLabeller):
            self._fix_rating_thresholds(queries)
        return queries

    def _fix_rating_thresholds(self, queries: list[Query]) -> None:
        labeller = self.labeller
        assert isinstance(labeller, OracleLabeller)
        if self.state.rating_thresholds is not None:
            labeller.thresholds = tuple(self.state.rating_thresholds)
        elif not labeller.thresholds:
            returns = [labeller.return_fn(q.observations[0]) for q in queries]
            self.state.rating_thresholds = list(labeller.fix_thresholds(returns))
            self.save()

    def send_answered(self) -> int:
        sent = 0
        for qid, item in list(self.state.answered.items()):
            try:
                self._store(item)
            except TransportError as exc:
                log.warning("label store unreachable (%s): label %s sent next round", exc, qid)
                break
            except LabelConflict as exc:
                # Labelled meanwhile by someone else with another value: theirs stands.
                log.warning("%s was labelled by someone else (%s): not counted", qid, exc)
                self.state.answered.pop(qid)
                self.state.skipped.append(qid)
                continue
            self.state.answered.pop(qid)
            self.state.sent.append(qid)
            sent += 1
        if sent:
            self.save()
        return sent

    def _store(self, item: dict[str, Any]) -> None:
        source = self.labeller.source
        episodes, label = item["episodes"], item["label"]
        if item["kind"] == "return":
            self.client.label_episode(episodes[0], float(label), source=source)
        elif item["kind"] == "preference":
            a, b = episodes
            self.client.prefer(
                self.task, a, b, str(label), source=source, preference_id=preference_id(a, b)
            )
        else:
            self.client.rate(self.task, episodes[0], int(label), source=source)
