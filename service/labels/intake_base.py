"""What the episode and the feedback intakes share: :class:`BatchIntake`, the batched write.

An intake checks items into writes (or their problems), hands the writes to its store in one
transaction (:func:`~spectator.service.labels.store_call.in_thread`), and answers every item
in order: with what its write stored (counted), or with its problem, an item the store
refused mapped to its problem by :meth:`BatchIntake._problem`. One item alone is a batch of
one whose problem is raised (:meth:`BatchIntake._single`); a batch parses each item on its
own (:func:`parse_item`), a bad one answered by its 422 (:meth:`BatchIntake._batch`).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Generic, Protocol, TypeVar, cast

from pydantic import BaseModel, ValidationError

from spectator.service.labels.episode_store import StoredEpisode
from spectator.service.labels.label_store import LabelStoreError
from spectator.service.labels.store_call import in_thread
from spectator.service.problem import ProblemError, problem_from_errors

__all__ = [
    "BatchIntake",
    "WriteStore",
    "episode_conflict_problem",
    "episode_missing_problem",
    "parse_item",
]

B = TypeVar("B", bound=BaseModel)
W = TypeVar("W")  # an item's write
R = TypeVar("R")  # what a write stored
W_contra = TypeVar("W_contra", contravariant=True)


def parse_item(model: type[B], item: Any) -> B | ProblemError:
    """One batch item as ``model`` (strict, as a whole body is), or its 422."""
    try:
        return model.model_validate(item)
    except ValidationError as exc:
        return problem_from_errors(exc.errors(include_url=False))


def episode_missing_problem(episode_id: str, otherwise: str) -> ProblemError:
    """404 ``episode-not-found``; ``otherwise``: what else the client may send instead."""
    return ProblemError(
        "episode-not-found",
        f"no episode {episode_id!r} is stored: store it first (POST /v1/episodes, "
        f"or a record: true session, stored when it is deleted), or {otherwise}",
        episode_id=episode_id,
    )


def episode_conflict_problem(e: StoredEpisode, origin: str, advice: str) -> ProblemError:
    """409 ``episode-conflict`` for the stored ``e``; ``origin`` follows "already stored",
    ``advice`` the stored episode's description."""
    return ProblemError(
        "episode-conflict",
        f"episode_id {e.episode_id!r} is already stored{origin} with other content "
        f"(task {e.task}, {e.steps} steps, source {e.source!r}); {advice}",
        episode_id=e.episode_id,
    )


class WriteStore(Protocol[W_contra, R]):
    """A store that does a list of writes in one transaction: per item, what it stored or
    why it failed."""

    def write(self, writes: Sequence[W_contra]) -> list[R | LabelStoreError]: ...


class BatchIntake(Generic[W, R]):
    """Writes plans of items (writes, or their answers already) through ``store``.

    Subclasses set ``store`` and ``_answers`` (the types of a plan's items that are answers
    already, not writes: :class:`ProblemError` and what is written), and map a store's errors
    to problems (:meth:`_problem`) and count what is stored (:meth:`_count`).
    """

    store: WriteStore[W, R]
    _answers: tuple[type, ...] = (ProblemError,)

    def _problem(self, error: LabelStoreError) -> ProblemError:
        raise error

    def _count(self, written: R) -> None:
        return None

    async def _write(self, plan: Sequence[W | R | ProblemError]) -> list[R | ProblemError]:
        """Writes the plan's writes in one transaction; every item's outcome, in order."""
        writes = [cast(W, p) for p in plan if not isinstance(p, self._answers)]
        results: list[R | LabelStoreError] = await in_thread(self.store.write, writes)
        done = iter(results)
        out: list[R | ProblemError] = []
        for p in plan:
            if isinstance(p, self._answers):
                out.append(cast("R | ProblemError", p))
                continue
            result = next(done)
            if isinstance(result, LabelStoreError):
                out.append(self._problem(result))
            else:
                self._count(result)
                out.append(result)
        return out

    async def _single(self, write: W) -> R:
        (outcome,) = await self._write([write])
        if isinstance(outcome, ProblemError):
            raise outcome
        return outcome

    async def _batch(
        self,
        items: Sequence[dict[str, Any]],
        form: Callable[[dict[str, Any]], type[B]],
        prepare: Callable[[B], Awaitable[W]],
    ) -> list[R | ProblemError]:
        """Each item parsed as ``form(item)`` and prepared into its write, or its problem;
        the writes written; each item's outcome, in order."""
        plan: list[W | R | ProblemError] = []
        for item in items:
            body = parse_item(form(item), item)
            try:
                if isinstance(body, ProblemError):
                    raise body
                plan.append(await prepare(body))
            except ProblemError as problem:
                plan.append(problem)
        return await self._write(plan)
