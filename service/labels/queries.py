"""Active queries: :class:`QueryService` proposes the stored episodes (or pairs) of a task most
worth labelling next (``GET /v1/queries``).

**Candidates.** For ``kind=return`` (``rating``): the task's stored episodes without a return
(a rating), as :class:`~spectator.service.labels.query_store.QueryStore` reads them; for
``kind=preference``: pairs of the task's stored episodes that no preference compares yet.
``unlabelled`` counts them all (for pairs, N(N − 1)/2 less the pairs compared).

**strategy=disagreement** (the default) scores candidates by an ensemble's disagreement
(:mod:`~spectator.service.labels.query_select`): the ``model`` asked for, which must be a
served ensemble of the task (422 ``not-an-ensemble`` otherwise), or else the task's served
ensemble chosen by :func:`ensemble_order` (409 ``no-ensemble`` when there is none). It scores
the most recent candidate episodes, at most ``SPECTATOR_QUERY_CANDIDATES`` of them and
``SPECTATOR_MAX_SCORED_STEPS`` steps in all (``candidates``); for preferences, pairs drawn
among those episodes (at most ``PAIR_PARTNERS`` per episode), with ``seed`` (default 0, so
the same store and model give the same proposals). Episodes the ensemble cannot score (a
return or hidden state that is not finite) are left out.

**strategy=hedged**: the same ensemble and candidates; ``n − n // 2`` proposals picked as
``disagreement`` picks them and ``n // 2`` drawn uniformly among the candidates left (pairs
sharing no episode with another proposal), with ``seed`` (default 0), proposed in turn
(first a picked one, then a drawn one, …); every proposal has its score.

**strategy=random**: ``n`` candidates drawn uniformly among all of them with ``seed``
(default: a fresh one, answered), no model; scores are null.

The label-database reads run in worker threads (a 503 when it does not answer,
:func:`~spectator.service.labels.store_call.in_thread`), the scoring and the pick in the
large-request thread (:func:`spectator.service.offload.in_thread`), so the event loop keeps
answering steps meanwhile.
"""

from __future__ import annotations

import logging
import secrets
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spectator.labelstore import model_task
from spectator.service.labels.query_schemas import QueryKind, QueryStrategy
from spectator.service.labels.query_select import (
    candidate_pairs,
    descriptors,
    draw_others,
    draw_pairs,
    hedged_split,
    interleave,
    pair_scores,
    pick_episodes,
    pick_pairs,
    random_pairs,
    return_scores,
)
from spectator.service.labels.query_store import PoolEpisode, QueryStore
from spectator.service.labels.store_call import in_thread
from spectator.service.labels.task_intake import TaskService
from spectator.service.labels.task_store import TaskDef
from spectator.service.model_resolver import ModelResolver
from spectator.service.offload import in_thread as in_large_thread
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.service.settings import Settings

__all__ = ["ARCH_PREFERENCE", "QueryService", "ensemble_order"]

log = logging.getLogger(__name__)

#: The architectures in the order an ensemble is chosen when the query names none.
ARCH_PREFERENCE = ("csc", "emb", "ins", "isnn")


def ensemble_order(served: ServedModel) -> tuple[int, bool, str]:
    """The key that sorts a task's served ensembles, the one a query uses first: by
    architecture (:data:`ARCH_PREFERENCE`: CSC first), the conventional name
    ``<task>-ens-<arch>`` before others, then by name."""
    arch = served.model.config.arch
    rank = ARCH_PREFERENCE.index(arch) if arch in ARCH_PREFERENCE else len(ARCH_PREFERENCE)
    conventional = served.name == f"{model_task(served.name)}-ens-{arch}"
    return rank, not conventional, served.name


class QueryService:
    """Proposes episodes (or pairs) to label; raises :class:`ProblemError`."""

    def __init__(
        self, settings: Settings, tasks: TaskService, store: QueryStore, resolver: ModelResolver
    ) -> None:
        self.max_candidates = settings.query_candidates
        self.max_steps = settings.max_scored_steps
        self.tasks = tasks
        self.store = store
        self.resolver = resolver

    # -- the model ------------------------------------------------------------------------------
    async def ensemble(
        self, spec: TaskDef, ref: str | None, strategy: str = "disagreement"
    ) -> ServedModel:
        """The ensemble that scores queries of ``spec``: ``ref``, checked, or the task's
        first by :func:`ensemble_order`."""
        if ref is not None:
            served = await self.resolver.resolve(ref)
            self._check(served, spec)
            return served
        self.resolver.check_loaded()
        registry = self.resolver.registry
        found = [
            m
            for name in registry.names()
            if model_task(name) == spec.name
            and (m := registry.latest(name)) is not None
            and m.ensemble
            and m.obs_dim == spec.obs_dim
        ]
        if not found:
            models = [n for n in registry.names() if model_task(n) == spec.name]
            listed = f"its served models are {', '.join(models)}" if models else "none is served"
            raise ProblemError(
                "no-ensemble",
                f"strategy={strategy} scores by an ensemble's disagreement, and no ensemble "
                f"of task {spec.name} is served ({listed}): serve an ensemble (spectator models "
                f"ensemble; it is served as {spec.name}-ens-<arch>) or use strategy=random",
                task=spec.name,
            )
        chosen = min(found, key=ensemble_order)
        return await self.resolver.resolve(chosen.name, chosen.version)

    @staticmethod
    def _check(served: ServedModel, spec: TaskDef) -> None:
        then = f"name an ensemble of task {spec.name} ({spec.name}-ens-<arch>), or leave model out"
        if model_task(served.name) != spec.name:
            why = f"{served.ref} is a model of task {model_task(served.name)}, not {spec.name}"
        elif not served.ensemble:
            why = f"{served.ref} is a single model, not an ensemble: it has no members to disagree"
        elif served.obs_dim != spec.obs_dim:
            why = (
                f"{served.ref} observes {served.obs_dim} features and task {spec.name} "
                f"{spec.obs_dim}: it cannot score the task's episodes"
            )
        else:
            return
        raise ProblemError("not-an-ensemble", f"{why}; {then}", model=served.name, task=spec.name)

    # -- the query ------------------------------------------------------------------------------
    async def propose(
        self,
        task: str,
        kind: QueryKind,
        n: int,
        strategy: QueryStrategy,
        model: str | None = None,
        seed: int | None = None,
    ) -> dict[str, Any]:
        """``GET /v1/queries``: the answer's JSON object."""
        spec = await self.tasks.spec(task)
        served = None if strategy == "random" else await self.ensemble(spec, model, strategy)
        if seed is None:
            seed = secrets.randbits(63) if strategy == "random" else 0
        answer: dict[str, Any] = {
            "task": spec.name,
            "kind": kind,
            "strategy": strategy,
            "model": served.name if served is not None else None,
            "version": served.version if served is not None else None,
            "seed": seed,
        }
        if kind == "preference":
            pool: list[PoolEpisode] = await in_thread(self.store.episodes, spec.name)
            compared: set[tuple[str, str]] = await in_thread(self.store.compared, spec.name)
            counted, items = await self._pairs(
                spec, pool, compared, n, served, seed, strategy == "hedged"
            )
            unlabelled = len(pool) * (len(pool) - 1) // 2 - len(compared)
        else:
            pool = await in_thread(self.store.unlabelled, spec.name, kind)
            counted, items = await self._episodes(spec, pool, n, served, seed, strategy == "hedged")
            unlabelled = len(pool)
        return answer | {"candidates": counted, "unlabelled": unlabelled, "items": items}

    def _recent(self, pool: Sequence[PoolEpisode]) -> list[PoolEpisode]:
        """The most recent of ``pool`` (oldest first), newest first: at most
        ``max_candidates`` and ``max_steps`` steps in all (but two at least)."""
        chosen: list[PoolEpisode] = []
        steps = 0
        for episode in reversed(pool):
            if len(chosen) >= self.max_candidates:
                break
            if steps + episode.steps > self.max_steps and len(chosen) >= 2:
                break
            chosen.append(episode)
            steps += episode.steps
        return chosen

    async def _views(
        self, spec: TaskDef, served: ServedModel, pool: Sequence[PoolEpisode]
    ) -> tuple[list[str], F32, F32]:
        """The ensemble's views of the most recent of ``pool`` it can score: their ids
        (newest first), member returns (M, K) and mean hidden states (M, K·H)."""
        recent = [e.episode_id for e in self._recent(pool)]
        found: dict[str, F32] = await in_thread(self.store.observations, spec.name, recent)
        ids = [i for i in recent if i in found]
        returns, hidden = await in_large_thread(served.member_views, [found[i] for i in ids])
        finite = np.isfinite(returns).all(axis=1) & np.isfinite(hidden).all(axis=1)
        if not finite.all():
            log.warning(
                "queries: %s cannot score %d of %s's episodes (not finite); left out",
                served.ref,
                int((~finite).sum()),
                spec.name,
            )
            ids = [i for i, ok in zip(ids, finite.tolist(), strict=True) if ok]
            returns, hidden = returns[finite], hidden[finite]
        return ids, returns, hidden

    async def _episodes(
        self,
        spec: TaskDef,
        pool: list[PoolEpisode],
        n: int,
        served: ServedModel | None,
        seed: int,
        hedged: bool = False,
    ) -> tuple[int, list[dict[str, Any]]]:
        if served is None:
            size = min(n, len(pool))
            drawn = np.random.default_rng(seed).choice(len(pool), size=size, replace=False)
            return len(pool), [{"episode_id": pool[i].episode_id, "score": None} for i in drawn]
        if not pool:
            return 0, []
        ids, returns, hidden = await self._views(spec, served, pool)

        def pick() -> tuple[list[int], F32]:
            scores = return_scores(returns)
            if not hedged:
                return pick_episodes(scores, descriptors(returns, hidden), n), scores
            by, drawn = hedged_split(n)
            picked = pick_episodes(scores, descriptors(returns, hidden), by)
            rng = np.random.default_rng(seed)
            return interleave(picked, draw_others(len(ids), picked, drawn, rng)), scores

        picked, scores = await in_large_thread(pick)
        return len(ids), [{"episode_id": ids[i], "score": scores[i]} for i in picked]

    async def _pairs(
        self,
        spec: TaskDef,
        pool: list[PoolEpisode],
        compared: set[tuple[str, str]],
        n: int,
        served: ServedModel | None,
        seed: int,
        hedged: bool = False,
    ) -> tuple[int, list[dict[str, Any]]]:
        rng = np.random.default_rng(seed)
        if served is None:
            ids = [e.episode_id for e in pool]

            def draw() -> list[tuple[int, int]]:  # every episode of the task: off the loop
                return random_pairs(len(ids), _indexed(compared, ids), n, rng)

            drawn = await in_large_thread(draw)
            m = len(ids)
            return m * (m - 1) // 2 - len(compared), [
                {"a": ids[x], "b": ids[y], "score": None} for x, y in drawn
            ]
        if len(pool) < 2:
            return 0, []
        ids, returns, hidden = await self._views(spec, served, pool)

        def pick() -> tuple[NDArray[np.int64], list[int], F32]:
            pairs = candidate_pairs(len(ids), _indexed(compared, ids), rng)
            scores = pair_scores(returns, pairs)
            if not hedged:
                return pairs, pick_pairs(pairs, scores, descriptors(returns, hidden), n), scores
            by, drawn = hedged_split(n)
            picked = pick_pairs(pairs, scores, descriptors(returns, hidden), by)
            return pairs, interleave(picked, draw_pairs(pairs, picked, drawn, rng)), scores

        pairs, picked, scores = await in_large_thread(pick)
        items = [
            {"a": ids[int(pairs[k, 0])], "b": ids[int(pairs[k, 1])], "score": scores[k]}
            for k in picked
        ]
        return len(pairs), items


def _indexed(compared: set[tuple[str, str]], ids: Sequence[str]) -> NDArray[np.int64]:
    """The ``compared`` pairs among ``ids`` as index pairs (P, 2)."""
    index = {episode_id: i for i, episode_id in enumerate(ids)}
    rows = [(index[a], index[b]) for a, b in compared if a in index and b in index]
    return np.array(rows, np.int64).reshape(-1, 2)
