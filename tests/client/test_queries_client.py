"""``queries()`` of both clients against the real app (issue 21): the typed result, what it
sends, the scores equal to the ensemble's spread computed in-process, pairs, the random
baseline by its seed, and the exceptions."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES, AppFactory, Forwarder, nav2d_member

from spectator.client import (
    AsyncRewardClient,
    Conflict,
    EpisodeProposal,
    NotFound,
    PairProposal,
    QueryResult,
    RewardClient,
    ValidationError,
)
from spectator.models import (
    EnsembleRewardModel,
    load_checkpoint,
    save_checkpoint,
)


@pytest.fixture(scope="module")
def query_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("query-client-models")
    ensemble = EnsembleRewardModel([nav2d_member(s) for s in range(3)])
    save_checkpoint(ensemble, root / "key-ens-csc" / "v1.safetensors", task="key")
    save_checkpoint(nav2d_member(9), root / "key-csc" / "v1.safetensors", task="key")
    return root


@pytest.fixture
def rc(make_app: AppFactory, query_models: Path) -> Any:
    forwarder = Forwarder(make_app(models_dir=query_models))
    client = RewardClient(
        "http://spectator.test", transport=httpx.MockTransport(forwarder), retries=FAST_RETRIES
    )
    client.forwarder = forwarder  # type: ignore[attr-defined]
    yield client
    client.close()


EPISODES = {
    f"e{i}": (np.random.default_rng(i).normal(size=(3 + i % 4, 2)) * (0.5 + i / 4)).astype(
        np.float32
    )
    for i in range(10)
}


def test_queries_on_the_real_app(rc: Any, query_models: Path) -> None:
    rc.add_episodes("key", [{"observations": x, "episode_id": e} for e, x in EPISODES.items()])
    rc.label_episode("e0", 1.0)
    rc.label_episode("e1", 2.0)
    result = rc.queries("key", n=3)
    assert isinstance(result, QueryResult)
    assert (result.task, result.kind, result.strategy) == ("key", "return", "disagreement")
    assert (result.model, result.version, result.seed) == ("key-ens-csc", 1, 0)
    assert (result.candidates, result.unlabelled) == (8, 8)
    assert len(result.items) == 3 and all(isinstance(i, EpisodeProposal) for i in result.items)
    assert not {"e0", "e1"} & set(result.episode_ids) and result.pairs == []
    model = load_checkpoint(query_models / "key-ens-csc" / "v1.safetensors").model
    assert isinstance(model, EnsembleRewardModel)
    std = {e: float(p.return_std) for e, p in zip(EPISODES, model.predict_with_std(
        list(EPISODES.values())), strict=True)}  # fmt: skip
    for item in result.items:
        assert isinstance(item, EpisodeProposal) and item.score is not None
        assert item.score == pytest.approx(std[item.episode_id], rel=1e-4)
    assert result.episode_ids[0] == max(set(EPISODES) - {"e0", "e1"}, key=std.__getitem__)
    seen = rc.forwarder.seen[-1]
    assert (seen.method, seen.path, seen.body) == ("GET", "/v1/queries", None)

    pairs = rc.queries("key", "preference", 4, model="key-ens-csc@1")
    assert pairs.kind == "preference" and len(pairs.pairs) == 4
    assert all(isinstance(i, PairProposal) and i.score is not None for i in pairs.items)
    flat = [e for pair in pairs.pairs for e in pair]
    assert len(flat) == len(set(flat)) and pairs.episode_ids == []

    drawn = rc.queries("key", "rating", 5, strategy="random", seed=42)
    assert (drawn.model, drawn.version, drawn.seed, drawn.unlabelled) == (None, None, 42, 10)
    assert all(i.score is None for i in drawn.items) and len(drawn.episode_ids) == 5
    assert rc.queries("key", "rating", 5, strategy="random", seed=42) == drawn


def test_queries_raise_the_services_errors(rc: Any) -> None:
    with pytest.raises(Conflict) as none:
        rc.queries("timer")
    assert none.value.type == "no-ensemble" and "strategy=random" in none.value.detail
    with pytest.raises(ValidationError) as single:
        rc.queries("key", model="key-csc")
    assert single.value.type == "not-an-ensemble"
    with pytest.raises(NotFound):
        rc.queries("nope")
    with pytest.raises(ValidationError) as bad:
        rc.queries("key", "label")
    assert bad.value.type == "invalid-request"
    with pytest.raises(ValidationError):
        rc.queries("key", n=101)
    with pytest.raises(TypeError, match="n:"):
        rc.queries("key", n=1.5)
    assert rc.queries("timer", strategy="random").items == ()  # no model needed


def test_the_async_client_has_queries(make_app: AppFactory, query_models: Path) -> None:
    forwarder = Forwarder(make_app(models_dir=query_models))
    transport = httpx.MockTransport(forwarder)
    with RewardClient("http://spectator.test", transport=transport) as sync:
        sync.add_episodes(
            "key", [{"observations": x, "episode_id": e} for e, x in EPISODES.items()]
        )
        expected = sync.queries("key", "preference", 3, seed=7)

    async def main() -> tuple[QueryResult, QueryResult]:
        async with AsyncRewardClient(
            "http://spectator.test", transport=transport, retries=FAST_RETRIES
        ) as arc:
            got = await arc.queries("key", "preference", 3, seed=7)
            with pytest.raises(Conflict):
                await arc.queries("timer", "rating")
            return got, await arc.queries("key", n=2, strategy="random", seed=1)

    got, drawn = asyncio.run(main())
    assert got == expected and len(got.pairs) == 3
    assert drawn.strategy == "random" and len(drawn.episode_ids) == 2
