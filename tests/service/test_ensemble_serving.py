"""The service serves an ensemble checkpoint: listed as ``<task>-ens-<arch>`` beside the
single model, with ``members``; sessions (one step, several, vector steps, micro-batched)
stream the members' mean reward and every member's h, and /v1/rewards scores the same.

The members' spread: session steps and vector steps answer ``reward_std``, equal to the
checkpoint's ``step_with_std`` run in-process one step at a time, on both session stores, on
the micro-batched and the large-request paths, and again for a retry; /v1/rewards answers
``reward_std`` and ``return_std``, equal to ``predict_with_std``. A single model answers
without these fields."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from service_helpers import AppFactory, make_model

from spectator.models import EnsembleRewardModel, load_checkpoint, save_checkpoint
from spectator.service.session_record import SessionRecord, pack, pack_answer, unpack

K = 3


@pytest.fixture(scope="module")
def ensemble_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """key-csc (one model), key-ens-csc (nav2d size) and toggle-ens-emb (toy), each v1."""
    root = tmp_path_factory.mktemp("ensembles")
    names = ("x", "y")
    save_checkpoint(
        make_model("csc", "nav2d", seed=7, obs_names=names), root / "key-csc" / "v1.safetensors",
        task="key",
    )  # fmt: skip
    csc = EnsembleRewardModel(
        [make_model("csc", "nav2d", seed=s, obs_names=names) for s in range(K)]
    )
    save_checkpoint(csc, root / "key-ens-csc" / "v1.safetensors", task="key")
    emb = EnsembleRewardModel([make_model("emb", seed=s) for s in range(K)])
    save_checkpoint(emb, root / "toggle-ens-emb" / "v1.safetensors", task="toggle")
    return root


@pytest.mark.parametrize("name", ["key-ens-csc", "toggle-ens-emb"])
@pytest.mark.parametrize("microbatch", [False, True])
def test_a_session_streams_an_ensemble(
    make_client: AppFactory,
    ensemble_dir: Path,
    rng: np.random.Generator,
    name: str,
    microbatch: bool,
) -> None:
    client = make_client(models_dir=ensemble_dir, microbatch=microbatch)
    listed = client.get("/v1/models").json()
    assert {"key-csc", "key-ens-csc", "toggle-ens-emb"} <= {m["name"] for m in listed["models"]}
    model = load_checkpoint(ensemble_dir / name / "v1.safetensors").model
    assert isinstance(model, EnsembleRewardModel)
    [info] = client.get(f"/v1/models/{name}").json()["versions"]
    assert info["hidden_size"] == K * model.member_hidden_size == model.hidden_size
    np.testing.assert_allclose(info["h0"], model.initial_state(1).h[0].numpy())

    obs = rng.normal(size=(7, 2)).astype(np.float32)
    created = client.post("/v1/sessions", json={"model": name})
    assert created.status_code == 201, created.text
    sid = created.json()["session_id"]
    np.testing.assert_allclose(created.json()["hidden"], model.initial_state(1).h[0].numpy())
    answers = [
        client.post(f"/v1/sessions/{sid}/steps", json={"t": t, "observations": [obs[t].tolist()]})
        for t in range(3)
    ]
    answers.append(
        client.post(f"/v1/sessions/{sid}/steps", json={"t": 3, "observations": obs[3:].tolist()})
    )
    assert all(a.status_code == 200 for a in answers), [a.text for a in answers]
    rewards = np.concatenate([a.json()["rewards"] for a in answers])
    hidden = np.concatenate([a.json()["hidden"] for a in answers])
    [expected] = model.predict_with_std([obs])
    np.testing.assert_allclose(rewards, expected.rewards, atol=1e-5)
    np.testing.assert_allclose(hidden, expected.hidden, atol=1e-5)

    scored = client.post("/v1/rewards", json={"model": name, "trajectories": [obs.tolist()]})
    assert scored.status_code == 200, scored.text
    np.testing.assert_allclose(scored.json()["rewards"][0], expected.rewards, atol=1e-5)
    summary = client.delete(f"/v1/sessions/{sid}").json()
    assert summary["return"] == pytest.approx(float(expected.returns), abs=1e-4)


def test_a_vector_step_steps_ensemble_sessions(
    make_client: AppFactory, ensemble_dir: Path, rng: np.random.Generator
) -> None:
    client = make_client(models_dir=ensemble_dir)
    refs = ["key-ens-csc", "toggle-ens-emb", "key-csc", "key-ens-csc"]
    sids = [client.post("/v1/sessions", json={"model": r}).json()["session_id"] for r in refs]
    obs = rng.normal(size=(len(refs), 5, 2)).astype(np.float32)
    got = np.zeros((len(refs), 5), np.float32)
    for t in range(5):
        items = [
            {"session_id": s, "t": t, "observation": obs[i, t].tolist()} for i, s in enumerate(sids)
        ]
        r = client.post("/v1/steps", json={"items": items})
        assert r.status_code == 200 and r.json()["errors"] == 0, r.text
        got[:, t] = [a["reward"] for a in r.json()["items"]]
    for i, ref in enumerate(refs):
        model = load_checkpoint(ensemble_dir / ref / "v1.safetensors").model
        np.testing.assert_allclose(got[i], model.predict([obs[i]])[0].rewards, atol=1e-5)


def test_a_recorded_ensemble_session_is_an_episode_of_its_task(
    make_client: AppFactory, ensemble_dir: Path, tmp_path: Path
) -> None:
    from sqlalchemy import select

    from spectator.labelstore import EPISODES
    from spectator.service.labels.label_store import LabelStore

    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    client = make_client(models_dir=ensemble_dir, label_store=url)
    body = {"model": "key-ens-csc", "record": True}
    sid = client.post("/v1/sessions", json=body).json()["session_id"]
    step = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [[0.1, 0.2]]})
    assert step.status_code == 200 and client.delete(f"/v1/sessions/{sid}").status_code == 200
    store = LabelStore(url)
    store.ensure_schema()
    with store.engine.connect() as conn:
        [row] = conn.execute(select(EPISODES)).all()
    store.engine.dispose()
    assert row.task == "key"


# -- the members' spread -------------------------------------------------------------------
TOL = {"atol": 1e-5, "rtol": 1e-5}
#: Request bodies over this go to the large-request thread (parsed, stepped and answered
#: there, the answer serialised in chunks): the long requests below, not the short ones.
LARGE_BODY = 1024


def _ensemble(ensemble_dir: Path, name: str) -> EnsembleRewardModel:
    model = load_checkpoint(ensemble_dir / name / "v1.safetensors").model
    assert isinstance(model, EnsembleRewardModel)
    return model


def _streamed(model: EnsembleRewardModel, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``step_with_std`` in-process, one step at a time: rewards (T,) and their std (T,)."""
    rewards, stds = [], []
    with torch.inference_mode():
        state = model.initial_state(1)
        for row in obs:
            mean, std, state = model.step_with_std(torch.from_numpy(row[None]), state)
            rewards.append(float(mean[0]))
            stds.append(float(std[0]))
    return np.float32(rewards), np.float32(stds)


def _store(request: pytest.FixtureRequest, store: str) -> dict[str, Any]:
    if store == "memory":
        return {}
    return {
        "session_store": request.getfixturevalue("redis_url"),
        "redis_prefix": request.getfixturevalue("redis_prefix"),
    }


def test_models_list_their_members(make_client: AppFactory, ensemble_dir: Path) -> None:
    client = make_client(models_dir=ensemble_dir)
    listed = {m["name"]: m for m in client.get("/v1/models").json()["models"]}
    assert {n: m["members"] for n, m in listed.items()} == {
        "key-csc": 1,
        "key-ens-csc": K,
        "toggle-ens-emb": K,
    }
    for name, members in (("key-csc", 1), ("key-ens-csc", K), ("toggle-ens-emb", K)):
        [info] = client.get(f"/v1/models/{name}").json()["versions"]
        assert info["members"] == members
        [pinned] = client.get(f"/v1/models/{name}@1").json()["versions"]
        assert pinned["members"] == members


@pytest.mark.parametrize("store", ["memory", "redis"])
@pytest.mark.parametrize("name", ["key-ens-csc", "toggle-ens-emb"])
@pytest.mark.parametrize("microbatch", [False, True])
def test_a_session_streams_the_members_std(
    make_client: AppFactory,
    ensemble_dir: Path,
    rng: np.random.Generator,
    request: pytest.FixtureRequest,
    store: str,
    name: str,
    microbatch: bool,
) -> None:
    client = make_client(
        models_dir=ensemble_dir,
        microbatch=microbatch,
        large_body_bytes=LARGE_BODY,
        **_store(request, store),
    )
    model = _ensemble(ensemble_dir, name)
    obs = rng.normal(size=(50, 2)).astype(np.float32)
    expected_rewards, expected_std = _streamed(model, obs)
    assert expected_std.min() > 1e-4  # the members disagree on every step: a real check
    sid = client.post("/v1/sessions", json={"model": name}).json()["session_id"]
    # one step at a time (micro-batched when on), four in one request (inline), then 43
    # (over 32 steps and over LARGE_BODY: stepped and answered in the large-request thread)
    spans = [(0, 1), (1, 2), (2, 3), (3, 7), (7, 50)]
    answers = []
    for start, stop in spans:
        body = {"t": start, "observations": obs[start:stop].tolist()}
        r = client.post(f"/v1/sessions/{sid}/steps", json=body)
        assert r.status_code == 200, r.text
        assert "x-spectator-replayed" not in r.headers
        answers.append(r)
    for (start, stop), r in zip(spans, answers, strict=True):
        assert len(r.json()["reward_std"]) == stop - start
    rewards = np.concatenate([r.json()["rewards"] for r in answers])
    std = np.concatenate([r.json()["reward_std"] for r in answers])
    np.testing.assert_allclose(rewards, expected_rewards, **TOL)
    np.testing.assert_allclose(std, expected_std, **TOL)
    [scored] = model.predict_with_std([obs])  # the same spread as the whole trajectory's
    np.testing.assert_allclose(std, scored.reward_std, **TOL)

    # A retry of the last request (long) and of a one-step request gets the same answer,
    # the same std byte for byte, and advances nothing.
    last = {"t": 7, "observations": obs[7:].tolist()}
    again = client.post(f"/v1/sessions/{sid}/steps", json=last)
    assert again.status_code == 200 and again.headers["x-spectator-replayed"] == "1"
    assert again.content == answers[-1].content
    one = {"t": 50, "observations": [obs[0].tolist()]}
    first = client.post(f"/v1/sessions/{sid}/steps", json=one)
    retried = client.post(f"/v1/sessions/{sid}/steps", json=one)
    assert retried.headers["x-spectator-replayed"] == "1"
    assert retried.content == first.content and "reward_std" in first.json()
    assert client.get(f"/v1/sessions/{sid}").json()["t"] == 51


@pytest.mark.parametrize("store", ["memory", "redis"])
def test_vector_steps_answer_the_members_std(
    make_client: AppFactory,
    ensemble_dir: Path,
    rng: np.random.Generator,
    request: pytest.FixtureRequest,
    store: str,
) -> None:
    client = make_client(models_dir=ensemble_dir, **_store(request, store))
    refs = ["key-ens-csc", "toggle-ens-emb", "key-csc", "key-ens-csc"]
    sids = [client.post("/v1/sessions", json={"model": r}).json()["session_id"] for r in refs]
    obs = rng.normal(size=(len(refs), 5, 2)).astype(np.float32)
    got = np.full((len(refs), 5), np.nan, np.float32)
    for t in range(5):
        items = [
            {"session_id": s, "t": t, "observation": obs[i, t].tolist()} for i, s in enumerate(sids)
        ]
        r = client.post("/v1/steps", json={"items": items})
        assert r.status_code == 200 and r.json()["errors"] == 0, r.text
        for i, answer in enumerate(r.json()["items"]):
            if refs[i] == "key-csc":
                assert "reward_std" not in answer  # a single model: no such field
            else:
                got[i, t] = answer["reward_std"]
        if t == 4:  # a retry of the whole vector step: the stored answers, std included
            again = client.post("/v1/steps", json={"items": items})
            assert again.content == r.content
    for i, ref in enumerate(refs):
        if ref != "key-csc":
            _, expected = _streamed(_ensemble(ensemble_dir, ref), obs[i])
            np.testing.assert_allclose(got[i], expected, **TOL)
    # The vector steps' stored answer is a session step's: a retry there replays it.
    one = {"t": 4, "observations": [obs[0, 4].tolist()]}
    replayed = client.post(f"/v1/sessions/{sids[0]}/steps", json=one)
    assert replayed.headers["x-spectator-replayed"] == "1"
    assert np.float32(replayed.json()["reward_std"]).tolist() == [got[0, 4]]  # bit for bit


def test_a_long_vector_step_answers_the_members_std(
    make_client: AppFactory, ensemble_dir: Path, rng: np.random.Generator
) -> None:
    """Over 64 items of one model (prepared in the large-request thread), a body over
    LARGE_BODY (parsed and answered there)."""
    client = make_client(models_dir=ensemble_dir, large_body_bytes=LARGE_BODY)
    n = 70
    sids = [
        client.post("/v1/sessions", json={"model": "key-ens-csc"}).json()["session_id"]
        for _ in range(n)
    ]
    obs = rng.normal(size=(n, 3, 2)).astype(np.float32)
    got = np.zeros((n, 3), np.float32)
    for t in range(3):
        items = [
            {"session_id": s, "t": t, "observation": obs[i, t].tolist()} for i, s in enumerate(sids)
        ]
        r = client.post("/v1/steps", json={"items": items})
        assert r.status_code == 200 and r.json()["errors"] == 0, r.text
        got[:, t] = [a["reward_std"] for a in r.json()["items"]]
    model = _ensemble(ensemble_dir, "key-ens-csc")
    expected = [p.reward_std for p in model.predict_with_std(list(obs))]
    np.testing.assert_allclose(got, np.stack(expected), **TOL)


@pytest.mark.parametrize("large", [False, True])
@pytest.mark.parametrize("name", ["key-ens-csc", "toggle-ens-emb"])
def test_rewards_answer_the_members_std(
    make_client: AppFactory, ensemble_dir: Path, rng: np.random.Generator, name: str, large: bool
) -> None:
    client = make_client(models_dir=ensemble_dir, large_body_bytes=LARGE_BODY if large else 65536)
    model = _ensemble(ensemble_dir, name)
    trajectories = [rng.normal(size=(n, 2)).astype(np.float32) for n in (40, 3, 1, 25)]
    r = client.post(
        "/v1/rewards", json={"model": name, "trajectories": [t.tolist() for t in trajectories]}
    )
    assert r.status_code == 200, r.text
    body = r.json()
    expected = model.predict_with_std(trajectories)
    assert len(body["reward_std"]) == len(body["return_std"]) == len(trajectories)
    for got_std, got_rewards, e in zip(body["reward_std"], body["rewards"], expected, strict=True):
        np.testing.assert_allclose(got_rewards, e.rewards, **TOL)
        np.testing.assert_allclose(got_std, e.reward_std, **TOL)
    np.testing.assert_allclose(body["return_std"], [e.return_std for e in expected], **TOL)
    np.testing.assert_allclose(body["returns"], [e.returns for e in expected], **TOL)
    assert min(body["return_std"]) > 1e-4


def test_a_single_model_answers_without_the_spread(
    make_client: AppFactory, ensemble_dir: Path, rng: np.random.Generator
) -> None:
    client = make_client(models_dir=ensemble_dir, microbatch=True)
    obs = rng.normal(size=(4, 2)).astype(np.float32)
    sid = client.post("/v1/sessions", json={"model": "key-csc"}).json()["session_id"]
    one = client.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": [obs[0].tolist()]})
    many = client.post(f"/v1/sessions/{sid}/steps", json={"t": 1, "observations": obs[1:].tolist()})
    again = client.post(
        f"/v1/sessions/{sid}/steps", json={"t": 1, "observations": obs[1:].tolist()}
    )
    assert [set(a.json()) for a in (one, many, again)] == [{"rewards", "hidden", "cell", "t"}] * 3
    assert again.content == many.content
    item = {"session_id": sid, "t": 4, "observation": obs[0].tolist()}
    vector = client.post("/v1/steps", json={"items": [item]}).json()
    assert set(vector["items"][0]) == {"session_id", "reward", "hidden", "cell", "t"}
    scored = client.post("/v1/rewards", json={"model": "key-csc", "trajectories": [obs.tolist()]})
    assert set(scored.json()) == {"model", "version", "rewards", "returns", "hidden"}


@pytest.mark.parametrize("answer_std", [False, True])
def test_a_stored_answer_keeps_its_std_through_packing(answer_std: bool) -> None:
    n, hs = 3, 2
    rewards = np.float32([0.5, -1.0, 2.0])
    hidden = np.float32([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    std = np.float32([0.01, 0.02, 0.03]) if answer_std else None
    rec = SessionRecord(
        session_id="session-aaaa",
        model="key-ens-csc",
        version=1,
        hidden_size=hs,
        t=n,
        state=np.zeros(2 * hs + 1, np.float32).tobytes(),
        total=1.5,
        created_at=1.0,
        expires_at=2.0,
        last_t=0,
        last_digest=b"12345678",
        last_answer=pack_answer(rewards, hidden, std),
        answer_std=answer_std,
    )
    assert len(rec.last_answer) == 4 * n * (1 + hs + int(answer_std))
    back = unpack(rec.session_id, pack(rec))
    assert back == rec
