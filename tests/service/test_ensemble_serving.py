"""Today's service serves an ensemble checkpoint unchanged: listed as ``<task>-ens-<arch>``
beside the single model, sessions (one step, several, vector steps, micro-batched) stream the
members' mean reward and every member's h, and /v1/rewards scores the same."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from service_helpers import AppFactory, make_model

from spectator.models import EnsembleRewardModel, load_checkpoint, save_checkpoint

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
