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


def test_vector_wrappers_give_each_recorded_episode_its_id(reward_client: RewardClient) -> None:
    """VecRemoteReward (SB3) and VectorRemoteReward (gymnasium) with record=True: the step
    that ends an episode gives its id, and once the wrapper is closed it can be labelled."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from spectator.client import VectorRemoteReward
    from spectator.client.sb3 import VecRemoteReward

    rc = reward_client
    before = rc.task("key")["episodes"]
    sb3 = VecRemoteReward(DummyVecEnv([lambda: make_env("key")] * 2), "key-csc", client=rc,
                          record=True)  # fmt: skip
    sb3.reset()
    ended: list[str] = []
    while len(ended) < 2:
        _, _, dones, infos = sb3.step(np.array([1, 2]))
        for info, done in zip(infos, dones, strict=True):
            assert ("spectator_episode_id" in info) == bool(done)
            if done:
                ended.append(info["spectator_episode_id"])
    sb3.close()
    vec = VectorRemoteReward(
        gym.vector.SyncVectorEnv([lambda: make_env("key")] * 2), "key-csc", client=rc, record=True
    )
    vec.reset(seed=0)
    while len(ended) < 4:
        _, _, terminated, truncated, info = vec.step(np.array([1, 2]))
        if "spectator_episode_id" in info:
            mask = info["_spectator_episode_id"]
            assert np.array_equal(mask, terminated | truncated)
            ended += list(info["spectator_episode_id"][mask])
    vec.close()
    assert len(set(ended)) == len(ended) and all(isinstance(e, str) for e in ended)
    for episode_id in ended:
        assert rc.label_episode(episode_id, 1.0)["episode_id"] == episode_id
    assert rc.task("key")["episodes"] >= before + len(ended)
