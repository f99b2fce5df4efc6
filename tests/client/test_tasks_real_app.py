"""The task, episode and label calls, the EpisodeRecorder and RemoteReward(record=True)
against the real app (Starlette's TestClient through a recording transport): the client's
side of the contract meets the service's. Skipped where the service has no task routes."""

from __future__ import annotations

import numpy as np
import pytest
from client_helpers import Forwarder
from counter_env import Counter, run_episode

from spectator.client import (
    Conflict,
    EpisodeRecorder,
    LabelConflict,
    NotFound,
    RemoteReward,
    RewardClient,
)
from spectator.client.api_calls import is_problem
from spectator.tasks.registry import make_env

pytest.importorskip("spectator.service.api.routes.tasks")


def test_tasks_episodes_and_labels_on_the_real_app(reward_client: RewardClient) -> None:
    rc = reward_client
    made = rc.create_task("counter", 2, obs_names=["t", "code"], description="a test task")
    assert made["name"] == "counter" and made["obs_dim"] == 2 and made["builtin"] is False
    assert (
        rc.create_task("counter", 2, obs_names=["t", "code"], description="a test task")["name"]
        == "counter"
    )
    with pytest.raises(Conflict):
        rc.create_task("counter", 3)
    with pytest.raises(Conflict):
        rc.create_task("key", 2)
    names = [t["name"] for t in rc.tasks()]
    assert "key" in names and names[-1] == "counter"
    with pytest.raises(NotFound):
        rc.task("nosuch")

    x = np.arange(6, dtype=np.float32).reshape(3, 2) / 10
    items = rc.add_episodes("counter", [x, {"observations": x + 1, "episode_id": "e1"}, x[:, :1]])
    assert [is_problem(i) for i in items] == [False, False, True]
    assert items[1]["episode_id"] == "e1" and items[0]["steps"] == 3
    assert rc.add_episodes("counter", [{"observations": x + 1, "episode_id": "e1"}])[0]["duplicate"]
    assert rc.label_episode("e1", 1.0)["episode_id"] == "e1"
    with pytest.raises(LabelConflict):
        rc.label_episode("e1", 2.0)
    with pytest.raises(NotFound):
        rc.label_episode("never-stored", 1.0)
    stored = rc.label_task("counter", x + 2, 3.0)
    assert stored["steps"] == 3 and stored["return"] == 3.0
    batch = rc.label_batch(
        [
            {"episode_id": items[0]["episode_id"], "return": 0.5},
            {"task": "counter", "observations": x + 3, "return": 4.0},
            {"episode_id": "never-stored", "return": 1.0},
        ]
    )
    assert batch["errors"] == 1 and is_problem(batch["items"][2])
    counter = rc.task("counter")
    assert counter["episodes"] == 4 and counter["labels"]["return"] == 4


def test_the_recorder_and_recorded_sessions_on_the_real_app(
    reward_client: RewardClient, forwarder: Forwarder
) -> None:
    rc = reward_client
    rc.create_task("counter", 2)
    with EpisodeRecorder(Counter(3), "counter", client=rc, label="env", flush_every=2) as env:
        ids = [run_episode(env, [1, 2, 0])["info"]["spectator_episode_id"] for _ in range(3)]
    assert env.episode_ids == ids and not env.unsent and not env.rejected
    assert rc.task("counter")["labels"]["return"] == 3

    before = rc.task("key")
    remote = RemoteReward(make_env("key"), "key-csc", client=rc, record=True)
    ran = run_episode(remote, [1] * 100, seed=0)
    episode_id = ran["info"]["spectator_episode_id"]
    assert episode_id == remote.last_episode_id
    labelled = rc.label_episode(episode_id, 1.0)
    assert labelled["steps"] == len(ran["rewards"])  # s_0 … s_{T-1}
    remote.close()
    after = rc.task("key")
    assert after["episodes"] == before["episodes"] + 1
    assert after["labels"]["return"] >= before["labels"]["return"] + 1
