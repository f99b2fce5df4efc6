"""The client against a real ``spectator serve`` (uvicorn, memory store) on 127.0.0.1:
remote and local wrappers give identical episodes over the wire, and a server killed with
SIGKILL mid-episode and restarted is recovered from by replay, with the rewards an
uninterrupted run would have had."""

from __future__ import annotations

from pathlib import Path

import e2e_helpers
import numpy as np
import pytest
from e2e_helpers import StartServer
from stable_baselines3.common.vec_env import DummyVecEnv

from spectator.client import RemoteReward, RetryPolicy, RewardClient
from spectator.client.sb3 import VecRemoteReward
from spectator.tasks.registry import make_env
from spectator.training import LocalReward

pytestmark = pytest.mark.slow

T = 100


def _episode(env, seed: int, actions: np.ndarray, on_step=None):
    obs, _ = env.reset(seed=seed)
    observations, rewards, infos = [obs], [], []
    for k, action in enumerate(actions):
        if on_step is not None:
            on_step(k)
        obs, reward, terminated, truncated, info = env.step(int(action))
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
    assert truncated and not terminated
    return np.stack(observations), np.asarray(rewards), infos


def test_remote_equals_local_over_the_wire(
    start_server: StartServer, e2e_models: Path, rng: np.random.Generator
) -> None:
    server = start_server()
    checkpoint = e2e_models / "key-csc" / "v1.safetensors"
    actions = rng.integers(0, 5, size=T)
    with RewardClient(server.url) as client:
        remote = RemoteReward(make_env("key"), "key-csc", client=client)
        local = LocalReward(make_env("key"), checkpoint)
        for seed in (1, 2):
            r_obs, r_rewards, _ = _episode(remote, seed, actions)
            l_obs, l_rewards, _ = _episode(local, seed, actions)
            np.testing.assert_allclose(r_obs, l_obs, atol=1e-5, rtol=1e-5)
            np.testing.assert_allclose(r_rewards, l_rewards, atol=1e-5, rtol=1e-5)
        remote.close()
        venv = VecRemoteReward(DummyVecEnv([lambda: make_env("key")] * 3), "key-csc", client=client)
        refs = [LocalReward(make_env("key"), checkpoint) for _ in range(3)]
        venv.seed(7)
        obs = venv.reset()
        np.testing.assert_allclose(
            obs, [r.reset(seed=7 + i)[0] for i, r in enumerate(refs)], atol=1e-5
        )
        for _ in range(T + 5):  # across the autoreset
            a = rng.integers(0, 5, size=3)
            obs, rewards, dones, infos = venv.step(a)
            assert dones.sum() in (0, 3)
            for i, ref in enumerate(refs):
                expected, reward, _, truncated, _ = ref.step(int(a[i]))
                assert rewards[i] == pytest.approx(reward, abs=1e-5)
                if truncated:
                    np.testing.assert_allclose(
                        infos[i]["terminal_observation"], expected, atol=1e-5, rtol=1e-5
                    )
                    expected, _ = ref.reset()
                np.testing.assert_allclose(obs[i], expected, atol=1e-5, rtol=1e-5)
        venv.close()


def test_a_server_killed_mid_episode_is_recovered_by_replay(
    start_server: StartServer,
    e2e_models: Path,
    rng: np.random.Generator,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    server = start_server()  # memory store: a restart forgets every session
    actions = rng.integers(0, 5, size=T)
    expected_obs, expected_rewards, _ = _episode(
        LocalReward(make_env("key"), e2e_models / "key-csc" / "v1.safetensors"), 4, actions
    )
    # Generous retries: requests made while the server restarts are resent until it answers.
    client = RewardClient(server.url, retries=RetryPolicy(retries=200, max_backoff_s=0.2))
    env = RemoteReward(make_env("key"), "key-csc", client=client)
    restarted = []

    def kill_and_restart(k: int) -> None:
        if k == 40:
            server.kill()  # SIGKILL
            monkeypatch.setattr(e2e_helpers, "free_port", lambda: server.port)
            restarted.append(start_server())  # the same port, and no sessions

    obs, rewards, infos = _episode(env, 4, actions, kill_and_restart)
    assert restarted and restarted[0].port == server.port and server.proc.returncode is not None
    assert infos[-1]["spectator"].replays == 1  # rebuilt once, by replay
    assert infos[39]["spectator"].session_id != infos[-1]["spectator"].session_id
    np.testing.assert_allclose(rewards, expected_rewards, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(obs, expected_obs, atol=1e-5, rtol=1e-5)
    env.close()
    client.close()
