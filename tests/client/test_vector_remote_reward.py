"""The vector adapters (gymnasium's VectorEnv and SB3's VecEnv): one POST /v1/steps per vector
step, every autoreset mode, terminal observations with their h, and each sub-environment's
episodes identical to a single-env LocalReward run."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from client_helpers import Forwarder
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from spectator.client import RewardClient, VectorRemoteReward
from spectator.client.sb3 import VecRemoteReward
from spectator.tasks import KeyOracle, NavigationEnv, OracleReward
from spectator.training import LocalReward

LENGTHS = (5, 7, 9)  # episode lengths of the sub-environments: resets fall on different steps
STEPS = 22
TOL = {"atol": 1e-5, "rtol": 1e-5}


def _sub(max_steps: int) -> Callable[[], gym.Env[Any, Any]]:
    return lambda: OracleReward(NavigationEnv(max_steps=max_steps), KeyOracle())


def _references(
    key_csc: Path, seed: int, observe: str = "h"
) -> tuple[list[LocalReward], np.ndarray]:
    envs = [LocalReward(_sub(n)(), key_csc, observe=observe) for n in LENGTHS]
    return envs, np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])


def _vector_steps(forwarder: Forwarder) -> int:
    return forwarder.count("POST", "/v1/steps")


@pytest.mark.parametrize(
    ("mode", "observe"),
    [
        (AutoresetMode.NEXT_STEP, "h"),
        (AutoresetMode.SAME_STEP, "h"),
        (AutoresetMode.SAME_STEP, "hc"),
    ],
)
def test_gymnasium_vector_episodes_equal_single_local_runs(
    mode: AutoresetMode,
    observe: str,
    reward_client: RewardClient,
    forwarder: Forwarder,
    key_csc: Path,
    rng: np.random.Generator,
) -> None:
    actions = rng.integers(0, 5, size=(STEPS, len(LENGTHS)))
    refs, ref_obs = _references(key_csc, seed=10, observe=observe)
    envs = VectorRemoteReward(
        SyncVectorEnv([_sub(n) for n in LENGTHS], autoreset_mode=mode),
        "key-csc",
        client=reward_client,
        observe=observe,
    )
    width = 4 if observe == "h" else 6  # [x, y, h_1, h_2 (, c_1, c_2)]
    assert envs.single_observation_space.shape == (width,)
    assert envs.observation_space.shape == (3, width)
    obs, info = envs.reset(seed=10)
    np.testing.assert_allclose(obs, ref_obs, **TOL)
    assert list(info["spectator"]["t"]) == [0, 0, 0]
    restart = [False] * len(LENGTHS)
    envs.stream.settle()  # the request for s_0 has been answered
    before = _vector_steps(forwarder)
    resets = 0
    for k in range(STEPS):
        obs, rewards, terminated, truncated, info = envs.step(actions[k])
        assert envs.observation_space.contains(obs)
        for i, ref in enumerate(refs):
            if restart[i]:  # NEXT_STEP: this step only resets the sub-environment
                expected, _ = ref.reset()
                reward, done = 0.0, False
                resets += 1
            else:
                expected, reward, term, trunc, _ = ref.step(int(actions[k, i]))
                done = term or trunc
                if done and mode == AutoresetMode.SAME_STEP:
                    np.testing.assert_allclose(info["final_obs"][i], expected, **TOL)
                    assert info["_final_obs"][i]
                    expected, _ = ref.reset()
                    resets += 1
            restart[i] = done and mode == AutoresetMode.NEXT_STEP
            np.testing.assert_allclose(obs[i], expected, **TOL)
            assert rewards[i] == pytest.approx(reward, abs=1e-5)
            assert bool(truncated[i]) == done and not terminated[i]
    assert resets >= 4  # the test crossed episode boundaries in every sub-environment
    envs.stream.settle()
    assert _vector_steps(forwarder) - before == STEPS  # one POST /v1/steps per vector step
    assert forwarder.count("POST", "/steps") - forwarder.count("POST", "/v1/steps") == 0
    ids = info["spectator"]["session_id"]
    assert len(set(ids)) == 3 and all(ids)
    envs.close()


def test_gymnasium_vector_partial_resets_without_autoreset(
    reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    refs, ref_obs = _references(key_csc, seed=20)
    envs = VectorRemoteReward(
        SyncVectorEnv([_sub(n) for n in LENGTHS], autoreset_mode=AutoresetMode.DISABLED),
        "key-csc",
        client=reward_client,
    )
    obs, _ = envs.reset(seed=20)
    np.testing.assert_allclose(obs, ref_obs, **TOL)
    for _ in range(STEPS):
        actions = rng.integers(0, 5, size=len(LENGTHS))
        obs, rewards, terminated, truncated, _ = envs.step(actions)
        for i, ref in enumerate(refs):
            expected, reward, *_ = ref.step(int(actions[i]))
            np.testing.assert_allclose(obs[i], expected, **TOL)
            assert rewards[i] == pytest.approx(reward, abs=1e-5)
        done = terminated | truncated
        if done.any():
            obs, _ = envs.reset(options={"reset_mask": done})
            for i in np.flatnonzero(done):
                np.testing.assert_allclose(obs[i], refs[i].reset()[0], **TOL)
    envs.close()


@pytest.mark.parametrize("observe", ["h", "hc"])
def test_sb3_vec_env_episodes_equal_single_local_runs(
    observe: str,
    reward_client: RewardClient,
    forwarder: Forwarder,
    app,
    key_csc: Path,
    rng: np.random.Generator,
) -> None:
    actions = rng.integers(0, 5, size=(STEPS, len(LENGTHS)))
    refs, ref_obs = _references(key_csc, seed=30, observe=observe)
    venv = VecRemoteReward(
        DummyVecEnv([_sub(n) for n in LENGTHS]), "key-csc", client=reward_client, observe=observe
    )
    width = 4 if observe == "h" else 6
    assert venv.observation_space.shape == (width,)
    venv.seed(30)
    obs = venv.reset()
    np.testing.assert_allclose(obs, ref_obs, **TOL)
    assert all(i["spectator"].session_id for i in venv.reset_infos)
    venv.stream.settle()
    before = _vector_steps(forwarder)
    terminals = 0
    for k in range(STEPS):
        if k == 12:  # the server loses one session mid-episode: the adapter replays it
            assert app.delete(f"/v1/sessions/{venv.stream.session_id(1)}").status_code == 200
        obs, rewards, dones, infos = venv.step(actions[k])
        assert rewards.dtype == np.float32
        for i, ref in enumerate(refs):
            expected, reward, term, trunc, _ = ref.step(int(actions[k, i]))
            assert rewards[i] == pytest.approx(reward, abs=1e-5)
            assert bool(dones[i]) == (term or trunc)
            if dones[i]:
                terminal = infos[i]["terminal_observation"]
                assert terminal.shape == (width,)  # [s_T ; h_{T-1}]: h is appended here too
                np.testing.assert_allclose(terminal, expected, **TOL)
                expected, _ = ref.reset()
                terminals += 1
            np.testing.assert_allclose(obs[i], expected, **TOL)
            spectator = infos[i]["spectator"]
            assert spectator.model == "key-csc" and spectator.session_id
    assert terminals >= 4
    venv.stream.settle()
    assert _vector_steps(forwarder) - before == STEPS  # one POST /v1/steps per vector step
    venv.close()
    assert "spectator_sessions_active 0.0" in app.get("/metrics").text


@pytest.mark.slow
def test_sb3_learns_from_the_adapter(reward_client: RewardClient) -> None:
    from stable_baselines3 import DQN

    venv = VecRemoteReward(DummyVecEnv([_sub(n) for n in LENGTHS]), "key-csc", client=reward_client)
    model = DQN(
        "MlpPolicy",
        venv,
        learning_starts=20,
        train_freq=4,
        buffer_size=500,
        policy_kwargs={"net_arch": [16]},
        device="cpu",
        seed=0,
    )
    model.learn(120)  # crosses terminal observations into the replay buffer
    stored = model.replay_buffer.next_observations[: model.replay_buffer.pos]
    assert stored.shape[-1] == 4 and np.isfinite(stored).all()
    venv.close()
