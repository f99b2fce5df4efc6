"""RemoteReward(record=True): the recorded episode becomes a stored episode when its session
is deleted, and the wrapper hands its id (the session id) to the user, to label it later
with ``client.label_episode``; against a MockTransport that answers as the contract says."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES
from contract_server import Call, ContractServer
from counter_env import Counter, run_episode

from spectator.client import RemoteReward, RewardClient


@pytest.fixture
def server() -> ContractServer:
    return ContractServer()


@pytest.fixture
def rc(server: ContractServer) -> RewardClient:
    return RewardClient("http://spectator.test", transport=server.transport(), retries=FAST_RETRIES)


def test_a_recorded_episode_is_stored_under_the_id_the_wrapper_gives(
    rc: RewardClient, server: ContractServer
) -> None:
    env = RemoteReward(Counter(4), "key-csc", client=rc, record=True)
    assert env.last_episode_id is None
    obs, _ = env.reset()
    seen, infos = [obs[:2]], []
    for action in [1, 2, 0, 1]:
        obs, _, terminated, _, info = env.step(action)
        seen.append(obs[:2])
        infos.append(info)
    assert terminated
    assert all("spectator_episode_id" not in i for i in infos[:-1])
    episode_id = infos[-1]["spectator_episode_id"]
    assert episode_id == env.last_episode_id == infos[-1]["spectator"].session_id
    # Deleted, and the answer read, before the step returned: the episode is stored now.
    assert episode_id not in server.sessions and not env._pool._closing
    stored = server.episodes[episode_id]
    assert stored["source"] == "session" and stored["session_id"] == episode_id
    np.testing.assert_array_equal(stored["x"], np.stack(seen[:-1]))  # s_0 … s_3, as scored
    labelled = rc.label_episode(episode_id, 7.0)
    assert labelled["episode_id"] == episode_id and labelled["steps"] == 4
    assert server.returns[episode_id]["return"] == 7.0

    second = run_episode(env, [0, 0, 0, 0])["info"]["spectator_episode_id"]
    assert second == env.last_episode_id != episode_id and second in server.episodes
    env.close()


def test_without_record_there_is_no_episode_id(rc: RewardClient, server: ContractServer) -> None:
    env = RemoteReward(Counter(3), "key-csc", client=rc)
    info = run_episode(env, [0, 0, 0])["info"]
    assert "spectator_episode_id" not in info and env.last_episode_id is None
    env.close()
    assert not server.episodes


def test_a_recovered_episode_is_stored_whole_under_the_new_session(
    rc: RewardClient, server: ContractServer
) -> None:
    lost: list[str] = []

    def before(call: Call) -> httpx.Response | None:
        if call.path.endswith("/steps") and call.body["t"] == 2 and not lost:
            session_id = call.path.split("/")[3]
            lost.append(session_id)
            server.lose_session(session_id)
        return None

    server.before = before
    env = RemoteReward(Counter(4), "key-csc", client=rc, record=True)
    ran = run_episode(env, [1, 1, 1, 1])
    episode_id = ran["info"]["spectator_episode_id"]
    assert lost and episode_id != lost[0] and ran["info"]["spectator"].replays == 1
    np.testing.assert_array_equal(server.episodes[episode_id]["x"], ran["seen"][:-1, :2])
    assert lost[0] not in server.episodes
    env.close()


def test_an_episode_cut_short_by_reset_is_not_reported(rc: RewardClient) -> None:
    env = RemoteReward(Counter(4), "key-csc", client=rc, record=True)
    env.reset()
    env.step(0)
    env.reset()
    assert env.last_episode_id is None
    env.close()
