"""An ensemble checkpoint's spread in the client: ``members`` in the model listings,
``reward_std`` in session steps (also after a lost session is replayed), ``reward_std`` and
``return_std`` from ``rewards()``, and ``reward_std`` in the infos of RemoteReward, LocalReward
and both vector wrappers, each equal to the checkpoint's ``step_with_std`` run in-process.
A single model gives None (or no key) everywhere."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import httpx
import numpy as np
import pytest
import torch
from client_helpers import FAST_RETRIES, AppFactory, Forwarder, nav2d_member
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from spectator.client import RemoteReward, RewardClient, VectorRemoteReward
from spectator.client.sb3 import VecRemoteReward
from spectator.models import (
    EnsembleRewardModel,
    load_checkpoint,
    save_checkpoint,
)
from spectator.tasks import KeyOracle, NavigationEnv, OracleReward
from spectator.tasks.registry import make_env
from spectator.training import LocalReward

K = 3
TOL = {"atol": 1e-5, "rtol": 1e-5}


@pytest.fixture(scope="module")
def ensemble_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """key-ens-csc (K members) and key-csc (one model), each v1."""
    root = tmp_path_factory.mktemp("ensemble-client-models")
    save_checkpoint(nav2d_member(300), root / "key-csc" / "v1.safetensors", task="key")
    ensemble = EnsembleRewardModel([nav2d_member(200 + k) for k in range(K)])
    save_checkpoint(ensemble, root / "key-ens-csc" / "v1.safetensors", task="key")
    return root


@pytest.fixture
def app(make_app: AppFactory, ensemble_models: Path) -> Any:
    return make_app(models_dir=ensemble_models)


@pytest.fixture
def client(app: Any) -> Iterator[RewardClient]:
    rc = RewardClient(
        "http://t", transport=httpx.MockTransport(Forwarder(app)), retries=FAST_RETRIES
    )
    yield rc
    rc.close()


def _path(ensemble_models: Path) -> Path:
    return ensemble_models / "key-ens-csc" / "v1.safetensors"


def _streamed(ensemble_models: Path, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The checkpoint's ``step_with_std`` in-process, one step at a time: rewards, std."""
    model = load_checkpoint(_path(ensemble_models)).model
    assert isinstance(model, EnsembleRewardModel)
    rewards, stds = [], []
    with torch.inference_mode():
        state = model.initial_state(1)
        for row in np.asarray(obs, np.float32):
            mean, std, state = model.step_with_std(torch.from_numpy(row[None]), state)
            rewards.append(float(mean[0]))
            stds.append(float(std[0]))
    return np.float32(rewards), np.float32(stds)


def test_models_show_their_members(client: RewardClient) -> None:
    assert {m.name: m.members for m in client.models()} == {"key-csc": 1, "key-ens-csc": K}
    assert client.model("key-ens-csc").members == K
    assert client.model("key-csc@1").members == 1


def test_session_steps_carry_the_members_std(
    client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    obs = rng.uniform(size=(9, 2)).astype(np.float32)
    expected_rewards, expected_std = _streamed(ensemble_models, obs)
    assert expected_std.min() > 1e-4
    with client.session("key-ens-csc") as session:
        steps = [session.step(o) for o in obs[:5]]
        steps.append(session.step(obs[5:]))  # four in one request
    std = np.concatenate([s.reward_std for s in steps if s.reward_std is not None])
    rewards = np.concatenate([s.rewards for s in steps])
    np.testing.assert_allclose(rewards, expected_rewards, **TOL)
    np.testing.assert_allclose(std, expected_std, **TOL)
    assert all(s.reward_std is not None and s.reward_std.dtype == np.float32 for s in steps)
    with client.session("key-csc") as single:
        assert single.step(obs[0]).reward_std is None
        assert single.step(obs[1:3]).reward_std is None


def test_a_replayed_session_keeps_the_members_std(
    app: Any, client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    obs = rng.uniform(size=(8, 2)).astype(np.float32)
    _, expected = _streamed(ensemble_models, obs)
    session = client.session("key-ens-csc")
    stds = [session.step(o).reward_std for o in obs[:4]]
    first = session.id
    assert app.delete(f"/v1/sessions/{first}").status_code == 200  # the server forgets it
    replayed = session.step(obs[4:6])  # rebuilt by replaying the episode, then these two
    assert replayed.replayed and session.id != first
    stds.append(replayed.reward_std)
    stds += [session.step(o).reward_std for o in obs[6:]]
    got = np.concatenate([s for s in stds if s is not None])
    np.testing.assert_allclose(got, expected, **TOL)
    # a vector step on a lost session is replayed too
    other = client.session("key-ens-csc")
    other.step(obs[0])
    assert app.delete(f"/v1/sessions/{other.id}").status_code == 200
    vector = client.step_vector([other], obs[1:2])
    assert vector.reward_std is not None
    np.testing.assert_allclose(vector.reward_std, expected[1:2], **TOL)
    session.close()
    other.close()


def test_rewards_carry_the_spread(
    client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    trajectories = [rng.uniform(size=(n, 2)).astype(np.float32) for n in (6, 2)]
    model = load_checkpoint(_path(ensemble_models)).model
    assert isinstance(model, EnsembleRewardModel)
    expected = model.predict_with_std(trajectories)
    scored = client.rewards("key-ens-csc", trajectories)
    assert scored.reward_std is not None and scored.return_std is not None
    for got, e in zip(scored.reward_std, expected, strict=True):
        np.testing.assert_allclose(got, e.reward_std, **TOL)
    np.testing.assert_allclose(scored.return_std, [e.return_std for e in expected], **TOL)
    single = client.rewards("key-csc", trajectories)
    assert single.reward_std is None and single.return_std is None


def test_remote_and_local_rewards_report_the_members_std(
    client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    actions = rng.integers(0, 5, size=30)
    remote = RemoteReward(make_env("key"), "key-ens-csc", client=client)
    local = LocalReward(make_env("key"), _path(ensemble_models))
    runs = []
    for env in (remote, local):
        obs, info = env.reset(seed=3)
        assert info["spectator"].reward_std is None  # nothing scored yet
        states, stds = [obs[:2]], []
        for a in actions:
            obs, _, terminated, truncated, info = env.step(int(a))
            stds.append(info["spectator"].reward_std)
            states.append(obs[:2])
            assert not (terminated or truncated)
        runs.append((np.float32(states[:-1]), np.float32(stds)))
        env.close()
    (remote_states, remote_std), (local_states, local_std) = runs
    np.testing.assert_allclose(remote_states, local_states, **TOL)
    _, expected = _streamed(ensemble_models, remote_states)
    np.testing.assert_allclose(remote_std, expected, **TOL)
    np.testing.assert_allclose(local_std, expected, **TOL)
    single = RemoteReward(make_env("key"), "key-csc", client=client)
    single.reset(seed=3)
    assert single.step(0)[4]["spectator"].reward_std is None
    single.close()
    local_single = LocalReward(make_env("key"), ensemble_models / "key-csc" / "v1.safetensors")
    local_single.reset(seed=3)
    assert local_single.step(0)[4]["spectator"].reward_std is None


LENGTHS = (4, 6, 100)  # sub-environments' episode lengths: resets on different steps
STEPS = 14


def _sub(max_steps: int) -> Callable[[], gym.Env[Any, Any]]:
    return lambda: OracleReward(NavigationEnv(max_steps=max_steps), KeyOracle())


class _Episodes:
    """Per environment: each episode's scored states and the reward std reported for them."""

    def __init__(self, first: np.ndarray) -> None:
        self.states: list[list[list[np.ndarray]]] = [[[s[:2]]] for s in first]
        self.stds: list[list[list[float]]] = [[[]] for _ in first]

    def scored(self, i: int, std: float) -> None:
        self.stds[i][-1].append(std)

    def next_state(self, i: int, state: np.ndarray) -> None:
        self.states[i][-1].append(state[:2])

    def new_episode(self, i: int, first: np.ndarray) -> None:
        self.states[i].append([first[:2]])
        self.stds[i].append([])

    def check(self, ensemble_models: Path) -> int:
        checked = 0
        for states, stds in zip(self.states, self.stds, strict=True):
            for episode, got in zip(states, stds, strict=True):
                if got:
                    _, expected = _streamed(ensemble_models, np.float32(episode[: len(got)]))
                    np.testing.assert_allclose(got, expected, **TOL)
                    checked += len(got)
        return checked


def test_the_gymnasium_vector_wrapper_reports_the_members_std(
    client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    envs = VectorRemoteReward(
        SyncVectorEnv([_sub(n) for n in LENGTHS], autoreset_mode=AutoresetMode.NEXT_STEP),
        "key-ens-csc",
        client=client,
    )
    obs, info = envs.reset(seed=4)
    assert np.isnan(info["spectator"]["reward_std"]).all()  # nothing scored yet
    episodes = _Episodes(obs)
    restarting = np.zeros(len(LENGTHS), bool)
    for _ in range(STEPS):
        obs, _, terminated, truncated, info = envs.step(rng.integers(0, 5, size=len(LENGTHS)))
        std = info["spectator"]["reward_std"]
        done = terminated | truncated
        for i in range(len(LENGTHS)):
            if restarting[i]:  # NEXT_STEP: the new episode's s_0, nothing scored
                assert np.isnan(std[i])
                episodes.new_episode(i, obs[i])
                continue
            episodes.scored(i, float(std[i]))
            if not done[i]:
                episodes.next_state(i, obs[i])
        restarting = done.copy()
    assert episodes.check(ensemble_models) >= STEPS * len(LENGTHS) - 4
    envs.close()
    single = VectorRemoteReward(SyncVectorEnv([_sub(9)] * 2), "key-csc", client=client)
    single.reset(seed=0)
    assert "reward_std" not in single.step(np.zeros(2, np.int64))[4]["spectator"]
    single.close()


def test_the_sb3_wrapper_reports_the_members_std(
    client: RewardClient, ensemble_models: Path, rng: np.random.Generator
) -> None:
    venv = VecRemoteReward(DummyVecEnv([_sub(n) for n in LENGTHS]), "key-ens-csc", client=client)
    venv.seed(5)
    obs = venv.reset()
    assert all(info["spectator"].reward_std is None for info in venv.reset_infos)
    episodes = _Episodes(obs)
    for _ in range(STEPS):
        venv.step_async(rng.integers(0, 5, size=len(LENGTHS)))
        obs, _, dones, infos = venv.step_wait()
        for i, info in enumerate(infos):
            std = info["spectator"].reward_std
            assert std is not None
            episodes.scored(i, std)
            if dones[i]:  # SB3 resets at once: obs is the new episode's s_0
                episodes.new_episode(i, obs[i])
            else:
                episodes.next_state(i, obs[i])
    assert episodes.check(ensemble_models) == STEPS * len(LENGTHS)
    venv.close()
    single = VecRemoteReward(DummyVecEnv([_sub(9)] * 2), "key-csc", client=client)
    single.reset()
    single.step_async(np.zeros(2, np.int64))
    assert all(info["spectator"].reward_std is None for info in single.step_wait()[3])
    single.close()
