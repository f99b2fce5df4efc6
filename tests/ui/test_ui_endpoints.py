"""The JSON routes the page reads (its episodes, a task's map, a model's probes) and the
page's files, through the app in-process (no browser needed)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from spectator.models import load_checkpoint
from spectator.service import Settings, create_app
from spectator.tasks import KeyOracle, MovingOracle
from spectator.training.probing import hidden_probes, reward_maps

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient

TOKEN = "endpoint-token-0123456789abcdef"


def _client(models: Path, tmp_path: Path, **settings: Any) -> Iterator[TestClient]:
    values: dict[str, Any] = {
        "models_dir": models,
        "poll_interval_s": 0,
        "label_store": f"sqlite:///{tmp_path / 'labels.sqlite'}",
    }
    with TestClient(create_app(Settings(**values, **settings))) as client:
        deadline = time.monotonic() + 30
        while client.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, client.get("/readyz").text
            time.sleep(0.02)
        yield client


@pytest.fixture
def client(ui_models: Path, tmp_path: Path) -> Iterator[TestClient]:
    yield from _client(ui_models, tmp_path)


@pytest.fixture
def stored(client: TestClient, episodes: list[tuple[np.ndarray, float]]) -> list[str]:
    """The first 6 Key episodes stored as key-0000 … key-0005; key-0001 has a return,
    key-0002 a rating, key-0003 and key-0004 a preference."""
    items = [
        {"task": "key", "episode_id": f"key-{i:04d}", "observations": s.tolist()}
        for i, (s, _) in enumerate(episodes[:6])
    ]
    assert client.post("/v1/episodes", json={"episodes": items}).json()["errors"] == 0
    client.post("/v1/labels", json={"episode_id": "key-0001", "return": 2.5, "source": "bob"})
    client.post(
        "/v1/ratings", json={"task": "key", "episode_id": "key-0002", "rating": "good"}
    ).raise_for_status()
    client.post(
        "/v1/preferences", json={"task": "key", "a": "key-0003", "b": "key-0004", "preferred": "b"}
    ).raise_for_status()
    return [item["episode_id"] for item in items]


def test_a_task_s_episodes_newest_first_with_their_labels(
    client: TestClient, stored: list[str]
) -> None:
    answer = client.get("/v1/tasks/key/episodes", params={"limit": 4, "offset": 1}).json()
    assert answer["task"] == "key" and answer["total"] == 6 and answer["offset"] == 1
    assert answer["scale"] == ["bad", "neutral", "good"]
    assert [e["episode_id"] for e in answer["items"]] == [
        "key-0004",
        "key-0003",
        "key-0002",
        "key-0001",
    ]
    by_id = {e["episode_id"]: e for e in answer["items"]}
    assert by_id["key-0001"]["labels"]["return"] == {"value": 2.5, "source": "bob"}
    assert by_id["key-0002"]["labels"]["rating"] == {"rating": "good", "index": 2, "source": "api"}
    assert by_id["key-0003"]["labels"]["preferences"] == 1
    assert by_id["key-0004"]["labels"] == {"return": None, "rating": None, "preferences": 1}
    assert by_id["key-0004"]["steps"] == 100 and by_id["key-0004"]["source"] == "api"
    unlabelled = client.get("/v1/tasks/key/episodes", params={"unlabelled": True}).json()
    assert [e["episode_id"] for e in unlabelled["items"]] == ["key-0005", "key-0000"]
    assert unlabelled["total"] == 2


def test_a_listing_of_an_unknown_task_or_a_bad_page_is_a_problem(client: TestClient) -> None:
    missing = client.get("/v1/tasks/nope/episodes")
    assert missing.status_code == 404 and missing.json()["type"].endswith(":task-not-found")
    assert client.get("/v1/tasks/key/episodes", params={"limit": 0}).status_code == 422
    assert client.get("/v1/tasks/key/episodes", params={"limit": 501}).status_code == 422
    empty = client.get("/v1/tasks/charger/episodes").json()
    assert empty["total"] == 0 and empty["items"] == []


def test_one_episode_with_its_observations_and_the_oracle(
    client: TestClient, stored: list[str], episodes: list[tuple[np.ndarray, float]]
) -> None:
    answer = client.get("/v1/episodes/key-0001").json()
    states = episodes[1][0]
    assert np.array_equal(np.array(answer["observations"], np.float32), states)
    assert answer["obs_names"] == ["x", "y"] and answer["task"] == "key"
    assert answer["labels"]["return"] == {"value": 2.5, "source": "bob"}
    trace = KeyOracle().run(states)
    assert np.allclose(answer["oracle"]["rewards"], trace.rewards)
    assert np.allclose(np.array(answer["oracle"]["hidden"]), trace.hidden)
    missing = client.get("/v1/episodes/key-9999")
    assert missing.status_code == 404 and missing.json()["type"].endswith(":episode-not-found")
    assert client.get("/v1/episodes/bad id!").status_code == 422


def test_a_user_task_s_episode_has_no_oracle(client: TestClient) -> None:
    client.post("/v1/tasks", json={"name": "cart", "obs_dim": 3}).raise_for_status()
    client.post(
        "/v1/episodes", json={"task": "cart", "episode_id": "c1", "observations": [[1, 2, 3]]}
    ).raise_for_status()
    answer = client.get("/v1/episodes/c1").json()
    assert answer["oracle"] is None and answer["obs_names"] is None
    assert answer["observations"] == [[1.0, 2.0, 3.0]]
    assert client.get("/v1/tasks/cart/layout").json() == {"task": "cart", "layout": None}


def test_the_map_of_the_2d_tasks(client: TestClient) -> None:
    key = client.get("/v1/tasks/key/layout").json()["layout"]
    zones = {z["name"]: z["rect"] for z in key["zones"]}
    assert zones["key"] == [0.4, 0.1, 0.6, 0.3] and zones["treasure"] == [0.4, 0.7, 0.6, 0.9]
    assert key["extent"] == [0.0, 1.0, 0.0, 1.0] and (key["x"], key["y"]) == (0, 1)
    charger = client.get("/v1/tasks/charger/layout").json()["layout"]
    assert {z["name"]: z["rect"] for z in charger["zones"]}["charge zone"] == [0.0, 0.0, 1.0, 0.3]
    moving = client.get("/v1/tasks/moving/layout").json()["layout"]
    assert "treasure" not in {z["name"] for z in moving["zones"]}
    left = MovingOracle().run(np.zeros((100, 2))).hidden[:, 0]
    assert np.allclose(moving["treasure_left"], left, atol=1e-6) and len(left) == 100
    assert moving["treasure_width"] == 0.2
    assert client.get("/v1/tasks/lunar_lander/layout").json()["layout"] is None
    assert client.get("/v1/tasks/nope/layout").status_code == 404


@pytest.mark.parametrize("name", ["key-csc", "key-ens-csc"])
def test_the_live_probe_is_what_spectator_probe_draws(
    client: TestClient, ui_models: Path, name: str
) -> None:
    answer = client.get(f"/v1/models/{name}/probe").json()
    model = load_checkpoint(ui_models / name / f"v{answer['version']}.safetensors").model
    assert answer["model"] == name and answer["task"] == "key" and answer["grid"] == 41
    with torch.inference_mode():
        maps = reward_maps(model, "key")
    assert [c["name"] for c in answer["contexts"]] == list(maps)
    for context in answer["contexts"]:
        grid, extent = maps[context["name"]]
        assert answer["extent"] == list(extent)
        assert np.allclose(np.array(context["rewards"]), grid, atol=1e-5)
        assert ("reward_std" in context) == (name == "key-ens-csc")
    probes = hidden_probes(model, "key")
    for probe in answer["probes"]:
        want = probes[probe["name"]]
        assert np.allclose(np.array(probe["hidden"]), want["hidden"], atol=1e-5)
        assert np.allclose(probe["rewards"], want["reward"], atol=1e-5)
        assert np.allclose(probe["oracle"], want["oracle"])
        assert np.allclose(np.array(probe["states"]), want["states"][:, :2])


def test_probing_a_pinned_version_and_the_problems(client: TestClient) -> None:
    assert client.get("/v1/models/key-csc@3/probe").json()["version"] == 3
    assert client.get("/v1/models/key-csc@9/probe").status_code == 404
    assert client.get("/v1/models/nope-csc/probe").status_code == 404
    assert client.get("/v1/models/Bad/probe").status_code == 422


def test_a_model_of_a_task_without_probes_is_a_422(tmp_path: Path) -> None:
    from spectator.models import ModelConfig, build_model, save_checkpoint

    models = tmp_path / "models"
    model = build_model(ModelConfig.from_preset("csc", "toy"))
    save_checkpoint(model, models / "dial-csc" / "v1.safetensors", task="dial")
    for client in _client(models, tmp_path):
        answer = client.get("/v1/models/dial-csc/probe")
        assert answer.status_code == 422 and answer.json()["type"].endswith(":no-probes")
        assert "timer, moving, key, charger, lunar_lander" in answer.json()["detail"]


def test_the_page_s_files_carry_a_strict_policy_and_revalidate(client: TestClient) -> None:
    page = client.get("/ui")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    policy = page.headers["content-security-policy"]
    assert "script-src 'self'" in policy and "connect-src 'self'" in policy
    assert page.headers["x-content-type-options"] == "nosniff"
    again = client.get("/ui", headers={"If-None-Match": page.headers["etag"]})
    assert again.status_code == 304 and again.content == b""
    script = client.get("/ui/js/app.js")
    assert script.headers["content-type"].startswith("text/javascript")
    missing = client.get("/ui/../pyproject.toml")
    assert missing.status_code == 404
    assert client.get("/ui/js/nope.js").json()["type"].endswith(":not-found")
    assert client.head("/ui/style.css").status_code == 200


def test_the_page_fetches_nothing_from_elsewhere() -> None:
    static = Path(__file__).resolve().parents[2] / "service" / "ui" / "static"
    for path in static.rglob("*"):
        if path.is_file():
            text = path.read_text()
            assert "http://" not in text.replace("http://www.w3.org/2000/svg", ""), path
            assert "https://" not in text, path


def test_the_session_check_needs_a_token_whenever_tokens_are_set(
    ui_models: Path, tmp_path: Path
) -> None:
    for client in _client(ui_models, tmp_path, api_tokens=TOKEN):  # scope: admin
        refused = client.get("/ui/session")
        assert refused.status_code == 401 and refused.headers["www-authenticate"].startswith(
            "Bearer"
        )
        assert (
            client.get(
                "/ui/session", headers={"Authorization": "Bearer wrong-token-xxxxxxxx"}
            ).status_code
            == 401
        )
        ok = client.get("/ui/session", headers={"Authorization": f"Bearer {TOKEN}"}).json()
        assert ok["tokens"] is True and ok["auth_scope"] == "admin"
        assert client.get("/ui").status_code == 200  # the files hold no data


def test_without_tokens_the_session_check_is_open(client: TestClient) -> None:
    assert client.get("/ui/session").json()["tokens"] is False


@pytest.mark.parametrize(
    "path",
    [
        "/v1/tasks/key/episodes",
        "/v1/episodes/key-0000",
        "/v1/tasks/key/layout",
        "/v1/models/key-csc/probe",
    ],
)
def test_with_scope_all_the_page_s_reads_need_the_token(
    ui_models: Path, tmp_path: Path, episodes: list[tuple[np.ndarray, float]], path: str
) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for client in _client(ui_models, tmp_path, api_tokens=TOKEN, auth_scope="all"):
        body = {"task": "key", "episode_id": "key-0000", "observations": episodes[0][0].tolist()}
        client.post("/v1/episodes", json=body, headers=auth).raise_for_status()
        refused = client.get(path)
        assert refused.status_code == 401 and refused.json()["type"].endswith(":unauthorized")
        assert client.get(path, headers=auth).status_code == 200


def test_with_scope_admin_the_page_s_reads_are_open(ui_models: Path, tmp_path: Path) -> None:
    for client in _client(ui_models, tmp_path, api_tokens=TOKEN):
        assert client.get("/v1/tasks/key/episodes").status_code == 200
        assert client.get("/v1/tasks/key/layout").status_code == 200
