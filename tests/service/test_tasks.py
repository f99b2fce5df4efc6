"""``/v1/tasks`` against SQLite and the real PostgreSQL: creation (201, a repeat 200, another
spec or a built-in name 409), validation, lookups (404), the listing with its built-in flags,
counts of episodes and labels in both forms, served models, persistence, and tokens."""

from __future__ import annotations

from pathlib import Path

import pytest
from service_helpers import AppFactory

from spectator.tasks.registry import TASKS

TOKEN = "a-task-token-0123456789"
CART = {"name": "cart", "obs_dim": 4, "obs_names": ["x", "v", "angle", "omega"]}


def test_a_task_is_created_once_and_never_changes(make_client: AppFactory, label_url: str) -> None:
    client = make_client(label_store=label_url)
    created = client.post("/v1/tasks", json=CART | {"description": "cart-pole"})
    assert created.status_code == 201, created.text
    assert created.headers["location"] == "/v1/tasks/cart"
    task = created.json()
    assert task == {
        "name": "cart",
        "obs_dim": 4,
        "obs_names": ["x", "v", "angle", "omega"],
        "description": "cart-pole",
        "builtin": False,
        "episodes": 0,
        "labels": {"return": 0, "preference": 0, "rating": 0},
        "by_source": {"return": {}, "preference": {}, "rating": {}},
        "scale": ["bad", "neutral", "good"],
        "ratings": {"bad": 0, "neutral": 0, "good": 0},
        "models": [],
    }
    again = client.post("/v1/tasks", json=CART | {"description": "cart-pole"})
    assert again.status_code == 200 and again.json() == task
    for other in (
        CART | {"description": "another"},
        CART,  # no description is another spec too
        CART | {"obs_dim": 2, "obs_names": ["x", "v"]},
        {"name": "cart", "obs_dim": 4},
    ):
        refused = client.post("/v1/tasks", json=other)
        assert refused.status_code == 409, other
        assert refused.headers["content-type"] == "application/problem+json"
        assert refused.json()["type"] == "urn:spectator:problem:task-conflict"
        assert refused.json()["task"] == "cart"
    assert client.get("/v1/tasks/cart").json() == task


def test_a_built_in_name_is_a_conflict_even_with_its_own_spec(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    key = TASKS["key"]
    for body in (
        {"name": "key", "obs_dim": 2, "obs_names": list(key.obs_names)},
        {"name": "lunar_lander", "obs_dim": 3},
    ):
        refused = client.post("/v1/tasks", json=body)
        assert refused.status_code == 409, refused.text
        assert refused.json()["type"].endswith(":task-conflict")
        assert "built-in" in refused.json()["detail"]
    assert [t["name"] for t in client.get("/v1/tasks").json()["tasks"]] == list(TASKS)


@pytest.mark.parametrize(
    "body",
    [
        {"name": "Cart", "obs_dim": 4},
        {"name": "2cart", "obs_dim": 4},
        {"name": "cart-pole", "obs_dim": 4},
        {"name": "c" * 65, "obs_dim": 4},
        {"name": "cart", "obs_dim": 0},
        {"name": "cart", "obs_dim": 4097},
        {"name": "cart", "obs_dim": True},
        {"name": "cart", "obs_dim": 4.0},
        {"name": "cart", "obs_dim": 2, "obs_names": ["x"]},
        {"name": "cart", "obs_dim": 2, "obs_names": ["x", "x"]},
        {"name": "cart", "obs_dim": 2, "obs_names": ["x", ""]},
        {"name": "cart", "obs_dim": 2, "description": "d" * 2001},
        {"name": "cart", "obs_dim": 2, "colour": "red"},
        {"obs_dim": 2},
    ],
)
def test_bad_specs_are_422_and_store_nothing(
    make_client: AppFactory, tmp_path: Path, body: dict
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}")
    answer = client.post("/v1/tasks", json=body)
    assert answer.status_code == 422, answer.text
    assert answer.json()["type"] == "urn:spectator:problem:invalid-request"
    assert len(client.get("/v1/tasks").json()["tasks"]) == len(TASKS)


def test_an_unknown_task_is_a_404(make_client: AppFactory, label_url: str) -> None:
    client = make_client(label_store=label_url)
    for name in ("cart", "toggle", "x" * 64):
        answer = client.get(f"/v1/tasks/{name}")
        assert answer.status_code == 404, name
        assert answer.headers["content-type"] == "application/problem+json"
        assert answer.json()["type"] == "urn:spectator:problem:task-not-found"
    assert client.get("/v1/tasks/" + "x" * 65).status_code == 422


def test_the_listing_puts_built_in_tasks_first_and_counts_each_label_once(
    make_client: AppFactory, label_url: str
) -> None:
    client = make_client(label_store=label_url)
    for name in ("zeta", "alpha"):
        assert client.post("/v1/tasks", json={"name": name, "obs_dim": 1}).status_code == 201
    episodes = {
        "episodes": [
            {"task": "alpha", "observations": [[0.5], [0.25]], "episode_id": "a1"},
            {"task": "alpha", "observations": [[0.5]], "episode_id": "a2"},
            {"task": "key", "observations": [[0.1, 0.2]], "episode_id": "k1"},
        ]
    }
    assert client.post("/v1/episodes", json=episodes).json()["errors"] == 0
    labels = {
        "labels": [
            {"episode_id": "a1", "return": 1.0},
            {"task": "alpha", "observations": [[0.75]], "return": 2.0, "episode_id": "a3"},
            {"model": "key-csc", "observations": [[0.1, 0.2]], "return": 0.5, "episode_id": "m1"},
            # A model-form label whose id is a labelled episode of the task counts once.
            {"episode_id": "k1", "return": 0.5},
            {"model": "key-csc", "observations": [[0.1, 0.2]], "return": 0.5, "episode_id": "k1"},
            {"model": "toggle-csc", "observations": [[0.1, 0.2]], "return": 1.0},
        ]
    }
    assert client.post("/v1/labels", json=labels).json()["errors"] == 0
    tasks = client.get("/v1/tasks").json()["tasks"]
    names = [t["name"] for t in tasks]
    assert names == [*TASKS, "alpha", "zeta"]
    by_name = {t["name"]: t for t in tasks}
    assert [t["builtin"] for t in tasks] == [True] * len(TASKS) + [False, False]
    assert by_name["alpha"]["episodes"] == 3 and by_name["alpha"]["labels"] == {
        "return": 2,
        "preference": 0,
        "rating": 0,
    }
    assert by_name["zeta"]["episodes"] == 0 and by_name["zeta"]["labels"] == {
        "return": 0,
        "preference": 0,
        "rating": 0,
    }
    assert by_name["key"]["episodes"] == 1 and by_name["key"]["labels"] == {
        "return": 2,
        "preference": 0,
        "rating": 0,
    }
    assert by_name["key"]["models"] == ["key-csc"]
    assert by_name["key"]["obs_names"] == ["x", "y"] and by_name["key"]["obs_dim"] == 2
    assert by_name["lunar_lander"]["obs_dim"] == 8 and by_name["lunar_lander"]["models"] == []
    # toggle-* are served, but "toggle" is no task: listed under none.
    assert all(not m.startswith("toggle-") for t in tasks for m in t["models"])
    for name in ("alpha", "key"):
        assert client.get(f"/v1/tasks/{name}").json() == by_name[name]


def test_a_created_task_outlives_the_server(make_client: AppFactory, label_url: str) -> None:
    first = make_client(label_store=label_url)
    assert first.post("/v1/tasks", json=CART).status_code == 201
    second = make_client(label_store=label_url)
    assert second.get("/v1/tasks/cart").json()["obs_names"] == CART["obs_names"]
    assert second.post("/v1/tasks", json=CART).status_code == 200
    assert second.post("/v1/tasks", json={"name": "cart", "obs_dim": 4}).status_code == 409


def test_creating_a_task_needs_a_token_when_tokens_are_set(
    make_client: AppFactory, tmp_path: Path
) -> None:
    client = make_client(label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", api_tokens=TOKEN)
    refused = client.post("/v1/tasks", json=CART)
    assert refused.status_code == 401 and refused.headers["www-authenticate"].startswith("Bearer")
    wrong = client.post("/v1/tasks", json=CART, headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401
    assert client.get("/v1/tasks/cart").status_code == 404  # nothing was stored
    ok = client.post("/v1/tasks", json=CART, headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 201
    # Reads follow SPECTATOR_AUTH_SCOPE (admin: open).
    assert client.get("/v1/tasks/cart").status_code == 200
    assert client.get("/v1/tasks").status_code == 200
    closed = make_client(
        label_store=f"sqlite:///{tmp_path / 'l.sqlite'}", api_tokens=TOKEN, auth_scope="all"
    )
    assert closed.get("/v1/tasks").status_code == 401
    assert closed.get("/v1/tasks/cart").status_code == 401


def test_a_down_label_store_answers_503(make_client: AppFactory) -> None:
    client = make_client(label_store="postgresql://postgres@127.0.0.1:1/nothing")
    for answer in (client.post("/v1/tasks", json=CART), client.get("/v1/tasks/cart")):
        assert answer.status_code == 503 and answer.headers["retry-after"] == "1"
        assert answer.json()["type"].endswith(":label-store-unavailable")
    # Built-in tasks need no database to be checked against, but counting needs it.
    assert client.get("/v1/tasks").status_code == 503
