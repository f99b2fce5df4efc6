"""EpisodeRecorder: which observations an episode holds (s_0 … s_{T-1}, as RemoteReward
pairs rewards), the label forms, batching, and that nothing is lost when the server is
unreachable; against a MockTransport that answers as the service contract says."""

from __future__ import annotations

import warnings
from typing import Any

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES
from contract_server import Call, ContractServer
from counter_env import Counter, run_episode
from gymnasium.utils.env_checker import check_env

from spectator.client import (
    EpisodeRecorder,
    NotFound,
    RecordedEpisode,
    RewardClient,
    Unauthorized,
)
from spectator.tasks.registry import make_env


@pytest.fixture
def server() -> ContractServer:
    return ContractServer()


@pytest.fixture
def rc(server: ContractServer) -> RewardClient:
    return RewardClient("http://spectator.test", transport=server.transport(), retries=FAST_RETRIES)


def test_check_env_passes(rc: RewardClient) -> None:
    for env in (
        EpisodeRecorder(make_env("key"), "key", client=rc, label="env"),
        EpisodeRecorder(Counter(), "key", client=rc),
    ):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is different from the unwrapped")
            warnings.filterwarnings("ignore", message=".*alternative render modes")
            check_env(env)
        env.close()
        env.close()  # a second close is harmless


@pytest.mark.parametrize("truncate", [False, True])
def test_an_episode_holds_the_states_acted_in(
    truncate: bool, rc: RewardClient, server: ContractServer
) -> None:
    env = EpisodeRecorder(Counter(4, truncate), "key", client=rc, flush_every=1)
    ran = run_episode(env, [1, 2, 0, 1])
    episode_id = ran["info"]["spectator_episode_id"]
    assert env.episode_ids == [episode_id] and env.last_episode_id == episode_id
    stored = server.episodes[episode_id]
    assert stored["steps"] == 4 == len(ran["rewards"])
    # s_0 … s_3: the reset's observation and each step's but the last (no action in s_4).
    np.testing.assert_array_equal(stored["x"], ran["seen"][:-1])
    np.testing.assert_array_equal(stored["x"], [[0, 0], [1, 11], [2, 22], [3, 30]])
    assert stored["source"] == "recorder" and episode_id not in server.returns
    assert server.count("POST", "/v1/episodes") == 1 and server.count("POST", "/v1/labels") == 0


def test_the_wrapper_changes_nothing_the_agent_sees(rc: RewardClient) -> None:
    plain = run_episode(Counter(), [1, 2, 0, 1])
    recorded = run_episode(EpisodeRecorder(Counter(), "key", client=rc), [1, 2, 0, 1])
    np.testing.assert_array_equal(plain["seen"], recorded["seen"])
    np.testing.assert_array_equal(plain["rewards"], recorded["rewards"])
    assert recorded["info"] == plain["info"] | {
        "spectator_episode_id": recorded["info"]["spectator_episode_id"]
    }
    env = EpisodeRecorder(Counter(), "key", client=rc)
    _, info = env.reset()
    _, _, _, _, info = env.step(0)
    assert "spectator_episode_id" not in info  # only at the episode's end


def test_label_env_is_the_sum_of_the_env_rewards(rc: RewardClient, server: ContractServer) -> None:
    env = EpisodeRecorder(Counter(4), "key", client=rc, label="env", source="sim", flush_every=1)
    ran = run_episode(env, [0, 0, 0, 0])
    episode_id = ran["info"]["spectator_episode_id"]
    assert server.returns[episode_id] == {"return": 100 + 101 + 102 + 103, "source": "sim"}
    (call,) = [c for c in server.calls if c.path == "/v1/labels"]
    [item] = call.body["labels"]
    assert set(item) == {"task", "observations", "return", "episode_id", "source"}
    assert item["task"] == "key" and item["episode_id"] == episode_id
    assert server.count("POST", "/v1/episodes") == 0


def test_a_label_function_sees_the_episode_pairwise(
    rc: RewardClient, server: ContractServer
) -> None:
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def label(observations: np.ndarray, rewards: np.ndarray) -> float | None:
        seen.append((observations, rewards))
        return None if observations[-1, 1] == 30 else float(observations[-1, 1])

    env = EpisodeRecorder(Counter(4), "key", client=rc, label=label, flush_every=2)
    first = run_episode(env, [0, 0, 0, 0])["info"]["spectator_episode_id"]
    second = run_episode(env, [2, 2, 2, 2])["info"]["spectator_episode_id"]
    observations, rewards = seen[0]
    assert observations.shape == (4, 2) and observations.dtype == np.float32
    np.testing.assert_array_equal(rewards, [100, 101, 102, 103])  # rewards[t]: step(a_t), of s_t
    np.testing.assert_array_equal(observations[:, 0], [0, 1, 2, 3])
    # The first episode ends in [3, 30]: unlabelled; the second in [3, 32]: labelled 32.
    assert first in server.episodes and first not in server.returns
    assert server.returns[second]["return"] == 32.0
    assert env.episode_ids == [second, first]  # labelled ones are sent first
    with pytest.raises(ValueError, match="not finite"):
        bad = EpisodeRecorder(Counter(1), "key", client=rc, label=lambda o, r: float("nan"))
        run_episode(bad, [0])


def test_episodes_are_sent_every_flush_every_and_on_close(
    rc: RewardClient, server: ContractServer
) -> None:
    env = EpisodeRecorder(Counter(2), "key", client=rc, flush_every=3)
    ids = [run_episode(env, [0, 1])["info"]["spectator_episode_id"] for _ in range(2)]
    assert server.count("POST", "/v1/episodes") == 0 and len(env.unsent) == 2
    ids.append(run_episode(env, [0, 1])["info"]["spectator_episode_id"])
    assert server.count("POST", "/v1/episodes") == 1 and env.episode_ids == ids
    [call] = [c for c in server.calls if c.path == "/v1/episodes"]
    assert [i["episode_id"] for i in call.body["episodes"]] == ids
    ids.append(run_episode(env, [0, 1])["info"]["spectator_episode_id"])
    env.reset()
    env.step(0)  # an episode cut short by close(): not stored
    env.close()
    assert server.count("POST", "/v1/episodes") == 2 and env.episode_ids == ids
    assert set(server.episodes) == set(ids) and not env.unsent
    with pytest.raises(RuntimeError, match="reset"):
        EpisodeRecorder(Counter(2), "key", client=rc).step(0)


def test_nothing_is_lost_while_the_server_is_unreachable(server: ContractServer) -> None:
    down = {"on": True}

    def before(call: Call) -> None:
        if down["on"] and call.method == "POST":
            raise httpx.ConnectError("connection refused")

    server.before = before
    rc = RewardClient("http://t", transport=server.transport(), retries=FAST_RETRIES)
    env = EpisodeRecorder(Counter(2), "key", client=rc, label="env", flush_every=2)
    ids = [run_episode(env, [0, 1])["info"]["spectator_episode_id"] for _ in range(2)]
    posts = server.count("POST", "/v1/labels")
    assert posts == 1 + FAST_RETRIES.retries  # tried (and retried) at the second episode
    assert len(env.unsent) == 2 and not env.episode_ids and not server.episodes
    ids.append(run_episode(env, [0, 1])["info"]["spectator_episode_id"])
    assert server.count("POST", "/v1/labels") == posts  # waits for flush_every more
    down["on"] = False
    ids.append(run_episode(env, [0, 1])["info"]["spectator_episode_id"])
    assert env.episode_ids == ids and not env.unsent  # all four, in order
    ids.append(run_episode(env, [0, 1])["info"]["spectator_episode_id"])
    env.close()
    assert env.episode_ids == ids and set(server.episodes) == set(ids)
    assert all(r["return"] == 201.0 for r in server.returns.values())


def test_close_warns_and_keeps_what_it_could_not_send(server: ContractServer) -> None:
    def before(call: Call) -> None:
        if call.method == "POST":
            raise httpx.ConnectError("connection refused")

    server.before = before
    rc = RewardClient("http://t", transport=server.transport(), retries=0)
    env = EpisodeRecorder(Counter(2), "key", client=rc, flush_every=10)
    episode_id = run_episode(env, [0, 1])["info"]["spectator_episode_id"]
    with pytest.warns(RuntimeWarning, match=r"1 finished episodes.*recorder\.unsent"):
        env.close()
    [kept] = env.unsent
    assert isinstance(kept, RecordedEpisode) and kept.episode_id == episode_id
    assert kept.observations.shape == (2, 2) and kept.ret is None
    server.before = None
    assert env.flush() == [episode_id]  # the client is the caller's: still usable
    assert episode_id in server.episodes


def test_an_episode_the_server_refuses_is_set_aside_with_its_message(
    rc: RewardClient, server: ContractServer
) -> None:
    server.max_steps = 3
    env = EpisodeRecorder(Counter(4), "key", client=rc, label="env", flush_every=1)
    with pytest.warns(
        RuntimeWarning, match=r"refused episode .* label.too.long.*4 steps, at most 3"
    ):
        run_episode(env, [0, 0, 0, 0])
    [(episode, problem)] = env.rejected
    assert problem["status"] == 422 and episode.observations.shape == (4, 2)
    assert not env.unsent and not env.episode_ids
    short = EpisodeRecorder(Counter(2), "key", client=rc, label="env", flush_every=1)
    run_episode(short, [0, 0])
    assert len(short.episode_ids) == 1 and not short.rejected


def test_a_refused_call_is_raised_and_its_episodes_kept(server: ContractServer) -> None:
    server.write_token = "secret"
    rc = RewardClient("http://t", transport=server.transport(), token="wrong", retries=0)
    env = EpisodeRecorder(Counter(2), "key", client=rc, flush_every=1)
    with pytest.raises(Unauthorized) as caught:
        run_episode(env, [0, 0])
    assert "recorder.unsent" in "".join(caught.value.__notes__)
    assert len(env.unsent) == 1
    server.write_token = None
    env.close()
    assert len(env.episode_ids) == 1 and not env.unsent


def test_the_task_is_checked_when_the_wrapper_is_made(rc: RewardClient) -> None:
    with pytest.raises(NotFound, match="nosuch"):
        EpisodeRecorder(Counter(), "nosuch", client=rc)
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        EpisodeRecorder(Counter(), "dial", client=rc)
    with pytest.raises(ValueError, match="label"):
        EpisodeRecorder(Counter(), "key", client=rc, label="oracle")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="flush_every"):
        EpisodeRecorder(Counter(), "key", client=rc, flush_every=0)


def test_a_user_task_of_its_own(rc: RewardClient, server: ContractServer) -> None:
    rc.create_task("counter", 2, obs_names=["t", "code"])
    with EpisodeRecorder(Counter(3), "counter", client=rc, label="env") as env:
        for _ in range(3):
            run_episode(env, [1, 1, 1])
    assert rc.task("counter")["episodes"] == 3
    assert rc.task("counter")["labels"] == {"return": 3}
    assert len(env.episode_ids) == 3 and all(
        server.returns[i]["return"] == 303 for i in env.episode_ids
    )


def test_a_recorder_that_made_its_own_client_still_sends_on_close(
    server: ContractServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spectator.client import episode_recorder

    def make(url: str, **kwargs: Any) -> RewardClient:
        return RewardClient(url, transport=server.transport(), **kwargs)

    monkeypatch.setattr(episode_recorder, "RewardClient", make)
    env = EpisodeRecorder(Counter(2), "key", url="http://t", label="env", flush_every=10)
    ids = [run_episode(env, [0, 1])["info"]["spectator_episode_id"] for _ in range(3)]
    assert not server.returns
    env.close()  # flushes before it closes the client it made
    assert set(server.returns) == set(ids) and not env.unsent
