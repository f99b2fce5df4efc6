"""The client's calls for tasks, stored episodes and labels by task (create_task, tasks,
task, add_episodes, label_task, label_episode, label_batch), sync and async, against a
MockTransport that answers as the service contract says (contract_server.py)."""

from __future__ import annotations

import asyncio
import json
import re

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES
from contract_server import Call, ContractServer

from spectator.client import (
    AsyncRewardClient,
    Conflict,
    LabelConflict,
    NotFound,
    RewardClient,
    TransportError,
    Unauthorized,
    ValidationError,
)
from spectator.client.api_calls import BATCH_ITEMS, is_problem
from spectator.client.errors import error_from_problem

HEX = re.compile(r"^[0-9a-f]{32}$")


@pytest.fixture
def server() -> ContractServer:
    return ContractServer()


@pytest.fixture
def rc(server: ContractServer) -> RewardClient:
    return RewardClient("http://spectator.test", transport=server.transport(), retries=FAST_RETRIES)


def _episodes(n: int, steps: int = 3, dim: int = 2, seed: int = 0) -> list[np.ndarray]:
    gen = np.random.default_rng(seed)
    return [gen.random((steps, dim), dtype=np.float32) for _ in range(n)]


# -- tasks -------------------------------------------------------------------------------------
def test_create_task_then_the_same_spec_again(rc: RewardClient, server: ContractServer) -> None:
    made = rc.create_task("pick", 3, obs_names=["a", "b", "c"], description="pick and place")
    assert made["name"] == "pick" and made["obs_dim"] == 3 and made["builtin"] is False
    assert made["obs_names"] == ["a", "b", "c"] and made["episodes"] == 0
    again = rc.create_task("pick", 3, obs_names=("a", "b", "c"), description="pick and place")
    assert again == made
    assert server.calls[0].body == {
        "name": "pick",
        "obs_dim": 3,
        "obs_names": ["a", "b", "c"],
        "description": "pick and place",
    }
    rc.create_task("bare", 1)
    assert server.calls[-1].body == {"name": "bare", "obs_dim": 1}  # no nulls sent


def test_a_taken_name_is_a_conflict(rc: RewardClient) -> None:
    rc.create_task("pick", 3)
    with pytest.raises(Conflict) as other:
        rc.create_task("pick", 4)
    assert other.value.type == "task-conflict" and other.value.status == 409
    with pytest.raises(Conflict, match="built-in"):
        rc.create_task("key", 2)
    with pytest.raises(ValidationError):
        rc.create_task("Not A Name", 2)


def test_tasks_and_task(rc: RewardClient) -> None:
    rc.create_task("zeta", 1)
    rc.create_task("alpha", 2)
    names = [t["name"] for t in rc.tasks()]
    assert names == ["key", "dial", "alpha", "zeta"]  # built-in first, then by name
    key = rc.task("key")
    assert key["builtin"] is True and key["obs_dim"] == 2 and key["models"] == ["key-csc"]
    rc.add_episodes("alpha", _episodes(2))
    rc.label_task("alpha", _episodes(1)[0] + 1, 2.0)
    alpha = rc.task("alpha")
    assert alpha["episodes"] == 3 and alpha["labels"] == {"return": 1}


def test_an_unknown_task_is_not_found_naming_it(rc: RewardClient) -> None:
    with pytest.raises(NotFound, match="nosuch") as caught:
        rc.task("nosuch")
    assert caught.value.type == "task-not-found"
    with pytest.raises(NotFound):
        rc.label_task("nosuch", [[0.0]], 1.0)


def test_the_new_problem_types_map_onto_the_tree() -> None:
    def cls(slug: str, status: int) -> type:
        return type(error_from_problem(status, {"type": f"urn:spectator:problem:{slug}"}))

    assert cls("task-not-found", 404) is NotFound
    assert cls("episode-not-found", 404) is NotFound
    assert cls("task-conflict", 409) is Conflict
    assert cls("episode-conflict", 409) is LabelConflict
    assert cls("label-conflict", 409) is LabelConflict
    assert cls("invalid-observations", 422) is ValidationError


# -- episodes ----------------------------------------------------------------------------------
def test_add_episodes_stores_arrays_and_dicts_and_returns_an_item_each(
    rc: RewardClient, server: ContractServer
) -> None:
    a, b, c = _episodes(3)
    items = rc.add_episodes(
        "key", [a, {"observations": b, "episode_id": "mine"}, {"observations": c, "source": "x"}]
    )
    assert [i["duplicate"] for i in items] == [False] * 3
    assert HEX.match(items[0]["episode_id"]) and items[1]["episode_id"] == "mine"
    assert [i["source"] for i in items] == ["api", "api", "x"]
    assert [i["steps"] for i in items] == [3, 3, 3]
    np.testing.assert_array_equal(server.episodes["mine"]["x"], b)  # float32 exact
    (call,) = server.calls
    assert call.path == "/v1/episodes" and len(call.body["episodes"]) == 3
    assert all(
        set(i) == {"task", "observations", "episode_id", "source"} for i in call.body["episodes"]
    )


def test_add_episodes_returns_problems_for_bad_items_and_stores_the_others(
    rc: RewardClient, server: ContractServer
) -> None:
    good, wide = _episodes(1)[0], _episodes(1, dim=3)[0]
    rc.add_episodes("key", [{"observations": good, "episode_id": "e1"}])
    items = rc.add_episodes(
        "key",
        [
            good,
            wide,
            {"observations": good, "episode_id": "e1"},  # the same again: a duplicate
            {"observations": good + 1, "episode_id": "e1"},  # other content
        ],
    )
    assert [is_problem(i) for i in items] == [False, True, False, True]
    assert items[1]["type"] == "urn:spectator:problem:invalid-observations"
    assert items[1]["status"] == 422 and items[1]["detail"]
    assert items[2]["duplicate"] is True
    assert items[3]["type"].endswith("episode-conflict")
    assert len(server.episodes) == 2
    unknown = rc.add_episodes("nosuch", [good])
    assert unknown[0]["type"].endswith("task-not-found")


def test_add_episodes_checks_its_arguments(rc: RewardClient) -> None:
    with pytest.raises(ValueError, match="return"):
        rc.add_episodes("key", [{"observations": [[0.0, 0.0]], "return": 1.0}])
    with pytest.raises(TypeError, match="shape"):
        rc.add_episodes("key", np.zeros((3, 2), np.float32))  # type: ignore[arg-type]
    items = rc.add_episodes("key", np.zeros((2, 3, 2), np.float32))  # (N, T, D) is N episodes
    assert len(items) == 2


def test_add_episodes_sends_batches_of_at_most_1000(
    rc: RewardClient, server: ContractServer
) -> None:
    episodes = _episodes(2 * BATCH_ITEMS + 5, steps=1)
    items = rc.add_episodes("key", episodes)
    sizes = [len(c.body["episodes"]) for c in server.calls]
    assert sizes == [1000, 1000, 5]
    assert len(items) == len(episodes) == len(server.episodes)
    assert len({i["episode_id"] for i in items}) == len(items)


def test_a_batch_too_large_for_the_server_is_split(server: ContractServer) -> None:
    server.body_limit = 4_000
    rc = RewardClient("http://t", transport=server.transport(), retries=FAST_RETRIES)
    items = rc.add_episodes("key", [*_episodes(40, steps=5), np.zeros((500, 2), np.float32)])
    assert sum(1 for i in items if is_problem(i)) == 1  # the one too large alone
    assert items[-1]["type"].endswith("body-too-large") and items[-1]["status"] == 413
    assert len(server.episodes) == 40
    stored = [c for c in server.calls if len(json.dumps(c.body, separators=(",", ":"))) <= 4_000]
    assert sum(len(c.body["episodes"]) for c in stored) == 40  # each stored once


def test_a_lost_answer_is_resent_and_stored_once(server: ContractServer) -> None:
    lost = []

    def after(call: Call, response: httpx.Response) -> None:
        if call.path == "/v1/episodes" and not lost:
            lost.append(call)
            raise httpx.ReadError("answer lost")

    server.after = after
    rc = RewardClient("http://t", transport=server.transport(), retries=FAST_RETRIES)
    items = rc.add_episodes("key", _episodes(3))
    assert lost and server.count("POST", "/v1/episodes") == 2
    assert [i["duplicate"] for i in items] == [True] * 3  # the resend found them stored
    assert len(server.episodes) == 3


def test_transport_errors_and_refused_calls_raise(server: ContractServer) -> None:
    def down(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused")

    offline = RewardClient("http://t", transport=httpx.MockTransport(down), retries=0)
    with pytest.raises(TransportError):
        offline.add_episodes("key", _episodes(1))
    server.write_token = "secret"
    rc = RewardClient("http://t", transport=server.transport(), retries=0)
    with pytest.raises(Unauthorized):
        rc.add_episodes("key", _episodes(1))
    with pytest.raises(Unauthorized):
        rc.label_batch([{"episode_id": "e", "return": 1.0}])


# -- labels ------------------------------------------------------------------------------------
def test_label_task_and_label_episode(rc: RewardClient, server: ContractServer) -> None:
    x = _episodes(1)[0]
    stored = rc.label_task("key", x, np.float32(1.5), episode_id="e1", source="human")
    assert stored["episode_id"] == "e1" and stored["return"] == 1.5 and stored["steps"] == 3
    assert server.calls[-1].body == {
        "task": "key",
        "observations": x.tolist(),
        "return": 1.5,
        "episode_id": "e1",
        "source": "human",
    }
    assert rc.label_task("key", x, 1.5, episode_id="e1")["duplicate"] is True
    with pytest.raises(LabelConflict):
        rc.label_task("key", x, 2.5, episode_id="e1")
    made_up = rc.label_task("key", x, 0.5)
    assert HEX.match(made_up["episode_id"])

    [later] = rc.add_episodes("key", [x + 1])
    labelled = rc.label_episode(later["episode_id"], 3.0)
    assert labelled["return"] == 3.0 and labelled["duplicate"] is False
    assert server.calls[-1].body == {
        "episode_id": later["episode_id"],
        "return": 3.0,
        "source": "api",
    }
    assert rc.label_episode(later["episode_id"], 3.0)["duplicate"] is True
    with pytest.raises(LabelConflict):
        rc.label_episode(later["episode_id"], 4.0)
    with pytest.raises(NotFound) as missing:
        rc.label_episode("never-stored", 1.0)
    assert missing.value.type == "episode-not-found"


def test_label_batch_takes_the_three_forms(rc: RewardClient, server: ContractServer) -> None:
    x = _episodes(1)[0]
    [plain] = rc.add_episodes("key", [x])
    answer = rc.label_batch(
        [
            {"model": "key-csc", "observations": x + 1, "return": 1},
            {"task": "key", "observations": x + 2, "return": np.float64(2.0), "episode_id": "t"},
            {"episode_id": plain["episode_id"], "return": 3.0, "source": "later"},
            {"episode_id": "missing", "return": 4.0},
            {"task": "nosuch", "observations": x, "return": 5.0},
        ]
    )
    assert answer["errors"] == 2
    items = answer["items"]
    assert [is_problem(i) for i in items] == [False, False, False, True, True]
    assert items[1]["episode_id"] == "t" and items[2]["source"] == "later"
    assert items[3]["type"].endswith("episode-not-found")
    sent = server.calls[-1].body["labels"]
    assert HEX.match(sent[0]["episode_id"])  # made up: a resend stores it once
    assert "observations" not in sent[2] and sent[0]["return"] == 1.0
    with pytest.raises(TypeError):
        rc.label_batch([("not", "a dict")])  # type: ignore[list-item]


def test_label_batch_splits_and_sums(rc: RewardClient, server: ContractServer) -> None:
    x = _episodes(1, steps=1)[0]
    items = [{"task": "key", "observations": x + i, "return": float(i)} for i in range(1500)]
    items.append({"episode_id": "missing", "return": 1.0})
    answer = rc.label_batch(items)
    assert [len(c.body["labels"]) for c in server.calls] == [1000, 501]
    assert len(answer["items"]) == 1501 and answer["errors"] == 1


# -- the asyncio client ------------------------------------------------------------------------
def test_the_async_client_has_the_same_calls(server: ContractServer) -> None:
    async def main() -> None:
        async with AsyncRewardClient(
            "http://t", transport=server.transport(), retries=FAST_RETRIES
        ) as arc:
            made = await arc.create_task("pick", 2, obs_names=["a", "b"])
            assert made["name"] == "pick"
            assert [t["name"] for t in await arc.tasks()][-1] == "pick"
            items = await arc.add_episodes("pick", _episodes(3))
            assert [i["steps"] for i in items] == [3, 3, 3]
            labelled = await arc.label_episode(items[0]["episode_id"], 1.0)
            assert labelled["task"] == "pick"
            stored = await arc.label_task("pick", _episodes(1, seed=4)[0], 2.0)
            assert stored["return"] == 2.0
            batch = await arc.label_batch([{"episode_id": items[1]["episode_id"], "return": 3}])
            assert batch["errors"] == 0
            assert (await arc.task("pick"))["labels"] == {"return": 3}
            with pytest.raises(NotFound):
                await arc.task("nosuch")
            with pytest.raises(Conflict):
                await arc.create_task("pick", 3)

    asyncio.run(main())
