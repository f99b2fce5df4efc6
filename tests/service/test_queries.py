"""``GET /v1/queries`` (issue 21): the stored unlabelled episodes (or pairs) an ensemble
disagrees on most, each with its score, equal to the members' spread computed in-process;
labelled episodes, compared pairs and self-pairs never proposed; ``n``, the candidate bounds
and the diversity rule (a copy of a proposed episode is not proposed beside it); the random
baseline, reproducible by its seed; the ensemble chosen, or named; every error a problem; the
scoring off the event loop. The selection rules themselves: test_query_select.py."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_helpers import AppFactory, make_model

from spectator.models import EnsembleRewardModel, load_checkpoint, save_checkpoint
from spectator.service.served_model import ServedModel

K = 4
TOKEN = "a-query-token-0123456789"
PROBLEM = "urn:spectator:problem:"


@pytest.fixture(scope="module")
def query_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """key-ens-csc (K nav2d CSC members) and key-ens-emb (toy) and key-csc, one model;
    dial-ens-emb (an ensemble of another task); charger-csc (a task without an ensemble)."""
    root = tmp_path_factory.mktemp("query-models")
    names = ("x", "y")
    csc = EnsembleRewardModel(
        [make_model("csc", "nav2d", seed=s, obs_names=names) for s in range(K)]
    )
    save_checkpoint(csc, root / "key-ens-csc" / "v1.safetensors", task="key")
    emb = EnsembleRewardModel([make_model("emb", seed=10 + s) for s in range(3)])
    save_checkpoint(emb, root / "key-ens-emb" / "v1.safetensors", task="key")
    save_checkpoint(make_model("csc", "nav2d", seed=7, obs_names=names),
                    root / "key-csc" / "v1.safetensors", task="key")  # fmt: skip
    dial = EnsembleRewardModel([make_model("emb", seed=20 + s) for s in range(2)])
    save_checkpoint(dial, root / "dial-ens-emb" / "v1.safetensors", task="dial")
    save_checkpoint(make_model("csc", seed=3), root / "charger-csc" / "v1.safetensors",
                    task="charger")  # fmt: skip
    return root


def _ensemble(root: Path, name: str = "key-ens-csc") -> EnsembleRewardModel:
    model = load_checkpoint(root / name / "v1.safetensors").model
    assert isinstance(model, EnsembleRewardModel)
    return model


def _episodes(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n episodes of 2 to 12 positions, spread over scales 0.2 to 3 (the members, trained on
    nothing, disagree more on some than on others)."""
    rng = np.random.default_rng(seed)
    return {
        f"e{i:03d}": (
            rng.normal(size=(int(rng.integers(2, 13)), 2)) * rng.uniform(0.2, 3.0)
        ).astype(np.float32)
        for i in range(n)
    }


def _store(client: Any, episodes: dict[str, np.ndarray], task: str = "key") -> None:
    items = [
        {"task": task, "episode_id": e, "observations": x.tolist()} for e, x in episodes.items()
    ]
    stored = client.post("/v1/episodes", json={"episodes": items})
    assert stored.status_code == 200 and stored.json()["errors"] == 0, stored.text


def _query(client: Any, **params: Any) -> dict[str, Any]:
    answer = client.get("/v1/queries", params=params)
    assert answer.status_code == 200, answer.text
    body: dict[str, Any] = answer.json()
    return body


def _problem(answer: Any, status: int, slug: str) -> dict[str, Any]:
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = answer.json()
    assert body["type"] == PROBLEM + slug, body
    return body


def _return_std(model: EnsembleRewardModel, episodes: dict[str, np.ndarray]) -> dict[str, float]:
    predictions = model.predict_with_std(list(episodes.values()))
    return {e: float(p.return_std) for e, p in zip(episodes, predictions, strict=True)}


def _member_returns(model: EnsembleRewardModel, episodes: dict[str, np.ndarray]) -> np.ndarray:
    """(N, K): each member's predicted return of each episode."""
    return np.stack(
        [[float(p.returns) for p in member.predict(list(episodes.values()))]
         for member in model.members],
        axis=1,
    )  # fmt: skip


@pytest.fixture
def client(make_client: AppFactory, query_models: Path, tmp_path: Path) -> Any:
    return make_client(models_dir=query_models, label_store=f"sqlite:///{tmp_path / 'l.sqlite'}")


# -- returns and ratings ---------------------------------------------------------------------
def test_return_queries_propose_what_the_members_disagree_on_most(
    client: Any, query_models: Path
) -> None:
    episodes = _episodes(40)
    _store(client, episodes)
    std = _return_std(_ensemble(query_models), episodes)
    ranked = sorted(std, key=std.__getitem__, reverse=True)
    labelled = ranked[:3] + ranked[-3:]  # the three the members disagree on most among them
    for e in labelled:
        done = client.post("/v1/labels", json={"episode_id": e, "return": 1.0})
        assert done.status_code == 201, done.text
    open_std = {e: s for e, s in std.items() if e not in labelled}

    answer = _query(client, task="key", n=8)
    assert {k: answer[k] for k in ("task", "kind", "strategy", "model", "version", "seed")} == {
        "task": "key", "kind": "return", "strategy": "disagreement",
        "model": "key-ens-csc", "version": 1, "seed": 0,
    }  # fmt: skip
    assert answer["unlabelled"] == answer["candidates"] == 34
    ids = [item["episode_id"] for item in answer["items"]]
    assert len(ids) == len(set(ids)) == 8 and not set(ids) & set(labelled)
    assert ids[0] == max(open_std, key=open_std.__getitem__)
    for item in answer["items"]:  # the members' std of the return, as /v1/rewards answers it
        assert item["score"] == pytest.approx(open_std[item["episode_id"]], rel=1e-4, abs=1e-6)
    top_half = sorted(open_std, key=open_std.__getitem__, reverse=True)[:17]
    assert set(ids) <= set(top_half)  # kept apart, yet among the most disputed
    assert _query(client, task="key", n=1)["items"] == answer["items"][:1]
    assert _query(client, task="key", n=8) == answer  # the same store and model: the same


def test_n_is_respected_and_nothing_unlabelled_is_an_empty_list(client: Any) -> None:
    empty = _query(client, task="key", n=5)
    assert (empty["items"], empty["candidates"], empty["unlabelled"]) == ([], 0, 0)
    episodes = _episodes(6, seed=1)
    _store(client, episodes)
    assert len(_query(client, task="key", n=4)["items"]) == 4
    assert len(_query(client, task="key", n=100)["items"]) == 6
    for e in episodes:
        assert client.post("/v1/labels", json={"episode_id": e, "return": 0.5}).is_success
    for strategy in ("disagreement", "random"):
        done = _query(client, task="key", n=3, strategy=strategy)
        assert (done["items"], done["unlabelled"]) == ([], 0)


def test_rating_queries_leave_rated_episodes_out(client: Any, query_models: Path) -> None:
    episodes = _episodes(12, seed=2)
    _store(client, episodes)
    rated = list(episodes)[:5]
    ratings = [{"task": "key", "episode_id": e, "rating": "good"} for e in rated]
    assert client.post("/v1/ratings", json={"ratings": ratings}).json()["errors"] == 0
    assert client.post("/v1/labels", json={"episode_id": "e005", "return": 2.0}).is_success
    answer = _query(client, task="key", kind="rating", n=100)
    assert answer["unlabelled"] == 7 and answer["kind"] == "rating"
    assert {i["episode_id"] for i in answer["items"]} == set(episodes) - set(rated)  # e005 too
    std = _return_std(_ensemble(query_models), episodes)
    for item in answer["items"]:
        assert item["score"] == pytest.approx(std[item["episode_id"]], rel=1e-4, abs=1e-6)
    returns = _query(client, task="key", kind="return", n=100)
    assert returns["unlabelled"] == 11 and "e005" not in {i["episode_id"] for i in returns["items"]}


def test_a_labelled_recorded_session_is_not_proposed_for_its_return(client: Any) -> None:
    sid = client.post("/v1/sessions", json={"model": "key-csc", "record": True}).json()[
        "session_id"
    ]
    steps = {"t": 0, "observations": [[0.1, 0.2], [0.3, 0.4]]}
    assert client.post(f"/v1/sessions/{sid}/steps", json=steps).status_code == 200
    assert client.post(f"/v1/sessions/{sid}/label", json={"return": 1.5}).status_code == 201
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200  # now a stored episode
    _store(client, _episodes(3, seed=3))
    returns = _query(client, task="key", n=10)
    assert returns["unlabelled"] == 3 and sid not in {i["episode_id"] for i in returns["items"]}
    ratings = _query(client, task="key", kind="rating", n=10)
    assert ratings["unlabelled"] == 4 and sid in {i["episode_id"] for i in ratings["items"]}


def test_a_copy_of_a_proposed_episode_is_not_proposed_beside_it(
    client: Any, query_models: Path
) -> None:
    episodes = _episodes(20, seed=4)
    std = _return_std(_ensemble(query_models), episodes)
    top = max(std, key=std.__getitem__)
    _store(client, episodes | {"copy": episodes[top]})  # the most disputed one, twice
    answer = _query(client, task="key", n=2)
    ids = [item["episode_id"] for item in answer["items"]]
    assert ids[0] in (top, "copy") and ids[1] not in (top, "copy")
    # Only when nothing else is left does the copy come back.
    assert {top, "copy"} <= {i["episode_id"] for i in _query(client, task="key", n=21)["items"]}


def test_the_candidates_are_the_most_recent_within_the_bounds(
    make_client: AppFactory, query_models: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    episodes = _episodes(12, seed=5)
    few = make_client(models_dir=query_models, label_store=url, query_candidates=5)
    _store(few, episodes)
    answer = _query(few, task="key", n=100)
    recent = list(episodes)[-5:]
    assert (answer["candidates"], answer["unlabelled"]) == (5, 12)
    assert sorted(i["episode_id"] for i in answer["items"]) == recent
    steps = sum(len(episodes[e]) for e in list(episodes)[-3:])
    short = make_client(models_dir=query_models, label_store=url, max_scored_steps=steps)
    assert _query(short, task="key", n=100)["candidates"] == 3
    pairs = _query(few, task="key", kind="preference", n=100)
    assert {e for i in pairs["items"] for e in (i["a"], i["b"])} <= set(recent)
    assert pairs["candidates"] == 10 and len(pairs["items"]) == 2  # 5 episodes: 10 pairs


# -- preferences ------------------------------------------------------------------------------
def _prefer(client: Any, pairs: list[tuple[str, str]]) -> None:
    body = {"preferences": [{"task": "key", "a": a, "b": b, "preferred": "a"} for a, b in pairs]}
    assert client.post("/v1/preferences", json=body).json()["errors"] == 0


def _pair_scores(returns: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    """The members' std of σ((R_k(a) − R_k(b)) / s), s the std of the mean returns."""
    scale = returns.mean(axis=1).std()
    diff = np.array([returns[a] - returns[b] for a, b in pairs]) / scale
    return np.asarray((1 / (1 + np.exp(-diff))).std(axis=1, ddof=1))


def test_preference_queries_propose_the_pairs_the_members_disagree_on(
    client: Any, query_models: Path
) -> None:
    episodes = _episodes(9, seed=6)  # 36 pairs: each episode has 8 others, all of them scored
    _store(client, episodes)
    ids = list(episodes)
    compared = [(ids[0], ids[1]), (ids[3], ids[2]), (ids[4], ids[8])]
    _prefer(client, compared)
    returns = _member_returns(_ensemble(query_models), episodes)
    done = {frozenset(p) for p in compared}
    open_pairs = [
        (i, j) for i in range(9) for j in range(i + 1, 9) if frozenset((ids[i], ids[j])) not in done
    ]
    expected = dict(zip(open_pairs, _pair_scores(returns, open_pairs), strict=True))

    answer = _query(client, task="key", kind="preference", n=100)
    assert (answer["kind"], answer["model"]) == ("preference", "key-ens-csc")
    assert answer["unlabelled"] == answer["candidates"] == 33
    items = answer["items"]
    assert len(items) == 4  # 9 episodes: no episode in two pairs
    seen = [e for item in items for e in (item["a"], item["b"])]
    assert len(seen) == len(set(seen)) and set(seen) <= set(ids)
    for item in items:
        assert item["a"] != item["b"] and frozenset((item["a"], item["b"])) not in done
        key = tuple(sorted((ids.index(item["a"]), ids.index(item["b"]))))
        assert item["score"] == pytest.approx(expected[key], rel=1e-4, abs=1e-6)
    best = max(expected, key=expected.__getitem__)
    first = items[0]
    assert {first["a"], first["b"]} == {ids[best[0]], ids[best[1]]}


def test_preference_candidates_are_drawn_not_enumerated(client: Any) -> None:
    episodes = _episodes(40, seed=7)
    _store(client, episodes)
    ids = list(episodes)
    compared = [(ids[i], ids[i + 1]) for i in range(0, 40, 2)]
    _prefer(client, compared)
    done = {frozenset(p) for p in compared}
    answer = _query(client, task="key", kind="preference", n=15)
    assert answer["unlabelled"] == 40 * 39 // 2 - 20
    assert 0 < answer["candidates"] <= 40 * 8  # PAIR_PARTNERS each, not 780
    seen = [e for item in answer["items"] for e in (item["a"], item["b"])]
    assert len(answer["items"]) == 15 and len(seen) == len(set(seen))
    assert all(frozenset((i["a"], i["b"])) not in done for i in answer["items"])
    again = _query(client, task="key", kind="preference", n=15)
    assert again == answer  # seed 0 by default
    other = _query(client, task="key", kind="preference", n=15, seed=5)
    assert other["seed"] == 5 and other["items"] != answer["items"]


# -- the random baseline ------------------------------------------------------------------------
def test_random_queries_are_reproducible_with_their_seed(client: Any) -> None:
    episodes = _episodes(30, seed=8)
    _store(client, episodes)
    labelled = list(episodes)[:10]
    for e in labelled:
        assert client.post("/v1/labels", json={"episode_id": e, "return": 1.0}).is_success
    first = _query(client, task="key", n=5, strategy="random", seed=11)
    assert (first["model"], first["version"], first["seed"]) == (None, None, 11)
    assert (first["candidates"], first["unlabelled"]) == (20, 20)
    assert all(i["score"] is None for i in first["items"])
    ids = [i["episode_id"] for i in first["items"]]
    assert len(set(ids)) == 5 and not set(ids) & set(labelled)
    assert _query(client, task="key", n=5, strategy="random", seed=11) == first
    assert _query(client, task="key", n=5, strategy="random", seed=12)["items"] != first["items"]
    fresh = _query(client, task="key", n=5, strategy="random")
    assert fresh == _query(client, task="key", n=5, strategy="random", seed=fresh["seed"])
    draws = set()
    for seed in range(40):
        draws |= {i["episode_id"] for i in _query(client, task="key", n=5, strategy="random",
                                                  seed=seed)["items"]}  # fmt: skip
    assert draws == set(episodes) - set(labelled)  # uniform over all of them, not the top

    pairs = _query(client, task="key", kind="preference", n=10, strategy="random", seed=3)
    seen = [e for i in pairs["items"] for e in (i["a"], i["b"])]
    assert len(pairs["items"]) == 10 and len(seen) == len(set(seen))
    assert all(i["score"] is None and i["a"] != i["b"] for i in pairs["items"])
    assert _query(client, task="key", kind="preference", n=10, strategy="random", seed=3) == pairs


def test_random_queries_need_no_model_and_skip_compared_pairs(client: Any) -> None:
    x = _episodes(4, seed=9)
    _store(client, x, task="timer")  # no model of timer is served
    ids = list(x)
    compared = [(ids[0], ids[1]), (ids[2], ids[3]), (ids[0], ids[2]), (ids[1], ids[3])]
    body = {"preferences": [{"task": "timer", "a": a, "b": b, "preferred": "b"}
                            for a, b in compared]}  # fmt: skip
    assert client.post("/v1/preferences", json=body).json()["errors"] == 0
    for seed in range(10):
        answer = _query(client, task="timer", kind="preference", strategy="random", seed=seed)
        assert (answer["unlabelled"], answer["candidates"]) == (2, 2)
        pairs = {frozenset((i["a"], i["b"])) for i in answer["items"]}
        assert pairs == {frozenset((ids[0], ids[3])), frozenset((ids[1], ids[2]))}
    one = _query(client, task="timer", kind="preference", strategy="random", n=1, seed=0)
    assert len(one["items"]) == 1
    _problem(client.get("/v1/queries", params={"task": "timer"}), 409, "no-ensemble")


def test_hedged_queries_alternate_picks_by_disagreement_with_draws(
    client: Any, query_models: Path
) -> None:
    episodes = _episodes(40, seed=12)
    _store(client, episodes)
    std = _return_std(_ensemble(query_models), episodes)
    picked = _query(client, task="key", n=5)["items"]  # disagreement's first five
    answer = _query(client, task="key", n=10, strategy="hedged")
    assert (answer["strategy"], answer["model"], answer["seed"]) == ("hedged", "key-ens-csc", 0)
    items = answer["items"]
    ids = [i["episode_id"] for i in items]
    assert len(ids) == len(set(ids)) == 10
    # odd places: what disagreement picks first, in its order; even places: drawn
    assert ids[0::2] == [i["episode_id"] for i in picked]
    assert not set(ids[1::2]) & set(ids[0::2])
    for item in items:  # every proposal scored, the drawn ones too
        assert item["score"] == pytest.approx(std[item["episode_id"]], rel=1e-4, abs=1e-6)
    assert _query(client, task="key", n=10, strategy="hedged") == answer  # seed 0 by default
    draws: set[str] = set()
    for seed in range(30):
        got = _query(client, task="key", n=10, strategy="hedged", seed=seed)["items"]
        assert [i["episode_id"] for i in got[0::2]] == ids[0::2]  # the picks do not move
        draws |= {i["episode_id"] for i in got[1::2]}
    assert draws == set(episodes) - set(ids[0::2])  # the draws reach every other episode

    pairs = _query(client, task="key", kind="preference", n=6, strategy="hedged")["items"]
    seen = [e for i in pairs for e in (i["a"], i["b"])]
    assert len(pairs) == 6 and len(seen) == len(set(seen))
    by_disagreement = _query(client, task="key", kind="preference", n=3)["items"]
    assert pairs[0::2] == by_disagreement
    _problem(client.get("/v1/queries", params={"task": "timer", "strategy": "hedged"}), 409,
             "no-ensemble")  # fmt: skip


# -- the ensemble ------------------------------------------------------------------------------
def test_the_ensemble_can_be_named(client: Any, query_models: Path) -> None:
    episodes = _episodes(8, seed=10)
    _store(client, episodes)
    emb = _query(client, task="key", n=3, model="key-ens-emb")
    assert (emb["model"], emb["version"]) == ("key-ens-emb", 1)
    std = _return_std(_ensemble(query_models, "key-ens-emb"), episodes)
    for item in emb["items"]:
        assert item["score"] == pytest.approx(std[item["episode_id"]], rel=1e-4, abs=1e-6)
    assert _query(client, task="key", n=3, model="key-ens-csc@1")["model"] == "key-ens-csc"


def test_every_bad_query_is_a_problem(client: Any) -> None:
    _store(client, _episodes(3, seed=11))
    _problem(client.get("/v1/queries", params={"task": "nope"}), 404, "task-not-found")
    for params in (
        {},
        {"task": "key", "kind": "label"},
        {"task": "key", "strategy": "best"},
        {"task": "key", "n": 0},
        {"task": "key", "n": 101},
        {"task": "key", "n": "ten"},
        {"task": "key", "seed": -1},
        {"task": "key", "seed": "x"},
    ):
        _problem(client.get("/v1/queries", params=params), 422, "invalid-request")
    for model in ("key-csc", "dial-ens-emb"):
        body = _problem(client.get("/v1/queries", params={"task": "key", "model": model}), 422,
                        "not-an-ensemble")  # fmt: skip
        assert model in body["detail"]
    _problem(client.get("/v1/queries", params={"task": "key", "model": "no-ens-csc"}), 404,
             "model-not-found")  # fmt: skip
    _problem(client.get("/v1/queries", params={"task": "key", "model": "key-ens-csc@9"}), 404,
             "model-version-not-found")  # fmt: skip
    _problem(client.get("/v1/queries", params={"task": "key", "model": "Key Ens"}), 422,
             "invalid-model-name")  # fmt: skip
    for task in ("charger", "timer"):  # one single model; nothing served
        body = _problem(client.get("/v1/queries", params={"task": task}), 409, "no-ensemble")
        assert "spectator models ensemble" in body["detail"]
        assert "strategy=random" in body["detail"]
    assert "charger-csc" in client.get("/v1/queries", params={"task": "charger"}).json()["detail"]


def test_a_down_label_store_answers_503(make_client: AppFactory, query_models: Path) -> None:
    client = make_client(
        models_dir=query_models, label_store="postgresql://postgres@127.0.0.1:1/nothing"
    )
    for params in (
        {"task": "key"},
        {"task": "key", "kind": "preference"},
        {"task": "key", "strategy": "random"},
    ):
        answer = client.get("/v1/queries", params=params)
        _problem(answer, 503, "label-store-unavailable")
        assert answer.headers["retry-after"] == "1"


def test_queries_are_reads_as_tokens_say(
    make_client: AppFactory, query_models: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    admin = make_client(models_dir=query_models, label_store=url, api_tokens=TOKEN)
    assert admin.get("/v1/queries", params={"task": "key"}).status_code == 200
    closed = make_client(
        models_dir=query_models, label_store=url, api_tokens=TOKEN, auth_scope="all"
    )
    _problem(closed.get("/v1/queries", params={"task": "key"}), 401, "unauthorized")
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert closed.get("/v1/queries", params={"task": "key"}, headers=auth).status_code == 200


def test_the_scoring_runs_off_the_event_loop(client: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    _store(client, _episodes(5, seed=12))
    threads: list[str] = []
    original = ServedModel.member_views

    def member_views(self: ServedModel, *args: Any, **kwargs: Any) -> Any:
        threads.append(threading.current_thread().name)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ServedModel, "member_views", member_views)
    for kind in ("return", "preference"):
        assert _query(client, task="key", kind=kind)["items"]
    assert len(threads) == 2 and all(t.startswith("spectator-large") for t in threads)


def test_member_views_are_what_the_ensemble_scores(query_models: Path) -> None:
    checkpoint = load_checkpoint(query_models / "key-ens-csc" / "v1.safetensors")
    served = ServedModel.from_checkpoint(checkpoint)
    episodes = list(_episodes(25, seed=13).values())
    returns, hidden = served.member_views(episodes, padded_cells=40)  # several batches
    model = _ensemble(query_models)
    predictions = model.predict_with_std(episodes)
    np.testing.assert_allclose(returns.mean(1), [p.returns for p in predictions], atol=1e-5)
    np.testing.assert_allclose(returns.std(1, ddof=1), [p.return_std for p in predictions],
                               atol=1e-5)  # fmt: skip
    np.testing.assert_allclose(hidden, [p.hidden.mean(0) for p in predictions], atol=1e-5)
    assert returns.shape == (25, K) and hidden.shape == (25, model.hidden_size)
