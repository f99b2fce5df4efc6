"""RemoteReward and LocalReward: the gymnasium contract, the timing convention (the same step
as OracleReward), identical episodes remote and local, latency hiding and recovery."""

from __future__ import annotations

import threading
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from client_helpers import LiveServer, StepGate, run_episodes
from gymnasium.utils.env_checker import check_env

from spectator.client import RemoteReward, RewardClient, SessionNotFound, SpectatorInfo
from spectator.models import load_checkpoint
from spectator.service import Settings, create_app
from spectator.tasks.registry import make_env, make_oracle
from spectator.training import LocalReward

T = 100  # NavigationEnv's episode length


def _actions(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 5, size=T)


@pytest.mark.parametrize(("arch", "observe"), [("csc", "h"), ("csc", "hc"), ("isnn", "hc")])
def test_check_env_passes_on_both_wrappers(
    arch: str, observe: str, reward_client: RewardClient, client_models: Path
) -> None:
    remote = RemoteReward(make_env("key"), f"key-{arch}", client=reward_client, observe=observe)
    path = client_models / f"key-{arch}" / "v1.safetensors"
    local = LocalReward(make_env("key"), path, observe=observe)
    for env in (remote, local):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is different from the unwrapped")
            warnings.filterwarnings("ignore", message=".*alternative render modes")
            warnings.filterwarnings("ignore", message=".*infinity")  # ±inf: the hidden dims
            check_env(env)
        env.close()


def test_the_hidden_dims_are_unbounded_and_absent_without_hidden_state(
    reward_client: RewardClient,
) -> None:
    env = RemoteReward(make_env("key"), "key-csc", client=reward_client)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box) and space.shape == (4,)
    assert space.dtype == np.float32
    np.testing.assert_array_equal(space.low, [0, 0, -np.inf, -np.inf])
    np.testing.assert_array_equal(space.high, [1, 1, np.inf, np.inf])
    env.close()
    flat = RemoteReward(make_env("key"), "key-isnn", client=reward_client)
    assert flat.observation_space.shape == (2,)
    obs, _ = flat.reset(seed=0)
    assert obs.shape == (2,)
    flat.close()
    with pytest.raises(ValueError, match=r"shape \(2,\).*observes"):
        RemoteReward(make_env("key", append_hidden=True), "key-csc", client=reward_client)


@pytest.mark.parametrize("observe", ["h", "hc", "htc"])
def test_remote_and_local_give_identical_episodes(
    observe: str, reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    actions = _actions(rng)
    remote = RemoteReward(make_env("key"), "key-csc", client=reward_client, observe=observe)
    local = LocalReward(make_env("key"), key_csc, observe=observe)
    r_obs, r_rewards, r_infos = run_episodes(remote, [3, 4], actions)
    l_obs, l_rewards, l_infos = run_episodes(local, [3, 4], actions)
    for a, b in zip(r_obs + r_rewards, l_obs + l_rewards, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5, rtol=1e-5)
    assert all(len(r) == T for r in r_rewards)
    assert np.ptp(r_rewards[0]) > 0.01  # the rewards move: a constant would prove nothing
    assert [i["spectator"] for i in r_infos[0]] == [i["spectator"] for i in l_infos[0]]
    remote.close()


def test_observe_hc_appends_the_models_own_h_and_c(
    reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    """[s_{t+1} ; h_t ; c_t], checked against the torch model stepped by hand."""
    actions = _actions(rng)
    env = RemoteReward(make_env("key"), "key-csc", client=reward_client, observe="hc")
    assert env.observation_space.shape == (6,)
    obs, rewards, _ = run_episodes(env, [5], actions)
    env.close()
    model = load_checkpoint(key_csc).model
    states = obs[0][:, :2]  # s_0 … s_T
    start = model.initial_state(1)
    np.testing.assert_allclose(obs[0][0, 2:], np.r_[start.h[0], start.c[0]], atol=1e-6)
    state = None
    for t in range(T):
        reward, h, state = model.predict_step(states[t : t + 1], state)
        np.testing.assert_allclose(rewards[0][t], reward[0], atol=1e-5)
        np.testing.assert_allclose(obs[0][t + 1, 2:4], h[0], atol=1e-5)
        np.testing.assert_allclose(obs[0][t + 1, 4:], state.c[0].numpy(), atol=1e-5, rtol=1e-5)
    assert np.ptp(obs[0][:, 4:]) > 0.1  # c moves


def test_observe_htc_appends_h_and_tanh_of_c(
    reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    """The same episode with "htc" is the "hc" one with tanh applied to the c half only."""
    actions = _actions(rng)
    episodes = {}
    for observe in ("hc", "htc"):
        env = RemoteReward(make_env("key"), "key-csc", client=reward_client, observe=observe)
        assert env.observation_space.shape == (6,)
        episodes[observe] = run_episodes(env, [5], actions)
        env.close()
    (hc,), hc_rewards, _ = episodes["hc"]
    (htc,), htc_rewards, _ = episodes["htc"]
    np.testing.assert_array_equal(hc_rewards[0], htc_rewards[0])
    np.testing.assert_array_equal(htc[:, :4], hc[:, :4])
    np.testing.assert_allclose(htc[:, 4:], np.tanh(hc[:, 4:]), atol=1e-6)
    assert np.abs(hc[:, 4:]).max() > 1.0 >= np.abs(htc[:, 4:]).max()  # tanh bounded something


def test_observe_is_checked(reward_client: RewardClient, key_csc: Path) -> None:
    with pytest.raises(ValueError, match="observe must be one of h, hc, htc"):
        RemoteReward(make_env("key"), "key-csc", client=reward_client, observe="c")
    with pytest.raises(ValueError, match="observe must be one of h, hc, htc"):
        LocalReward(make_env("key"), key_csc, observe="hidden")


def test_the_reward_of_a_step_scores_the_state_the_action_was_taken_in(key_csc: Path) -> None:
    """Step k returns the model's reward for s_{k-1} and [s_k ; h_{k-1}], at the step where
    OracleReward (the wrapped env) pays the oracle's reward for s_{k-1}."""
    env = LocalReward(make_env("key"), key_csc)
    # From the key box up into the treasure, wait there, then back down: the oracle pays 1
    # exactly for the states inside the treasure.
    actions = [4] * 6 + [0] * 20 + [3] * 6 + [0] * 68
    obs, info = env.reset(seed=5, options={"position": [0.5, 0.2]})
    observations, rewards, env_rewards = [obs], [], []
    for action in actions:
        obs, reward, _, truncated, info = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        env_rewards.append(info["spectator"].env_reward)
    assert truncated and len(rewards) == T
    states = np.stack(observations)[:, :2]  # s_0 … s_T
    prediction = load_checkpoint(key_csc).model.predict([states[:T]])[0]  # s_0 … s_{T-1}
    np.testing.assert_allclose(rewards, prediction.rewards, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(
        np.stack(observations)[1:, 2:], prediction.hidden, atol=1e-5, rtol=1e-5
    )
    np.testing.assert_allclose(observations[0][2:], env.h0)
    oracle = make_oracle("key")
    h, oracle_rewards = oracle.initial_hidden(), []
    for s in states[:T]:
        h, r = oracle.step(h, s)
        oracle_rewards.append(r)
    assert 5 <= sum(oracle_rewards) < T  # paid for some states, not all
    np.testing.assert_array_equal(env_rewards, oracle_rewards)


def test_info_carries_the_session_and_the_step_index(
    app, reward_client: RewardClient, rng: np.random.Generator
) -> None:
    env = RemoteReward(make_env("key"), "key-csc", client=reward_client)
    _, info = env.reset(seed=1)
    first: SpectatorInfo = info["spectator"]
    assert (first.model, first.version, first.t, first.env_reward) == ("key-csc", 1, 0, None)
    assert first.session_id is not None
    for t in range(1, 4):
        *_, info = env.step(0)
        assert info["spectator"].t == t and info["spectator"].session_id == first.session_id
    assert app.get(f"/v1/sessions/{first.session_id}").json()["t"] in (3, 4)  # s_3 in flight
    env.reset(seed=2)
    env.close()
    metrics = app.get("/metrics").text
    assert "spectator_sessions_active 0.0" in metrics  # close() deleted every session


def test_the_request_for_a_state_leaves_before_the_agent_acts_and_the_env_steps_first(
    app_settings: dict, key_csc: Path
) -> None:
    """Over real sockets: s_t's request reaches the server before the agent has acted on
    s_t, and the wrapper waits for the answer only after the environment has taken a_t
    (the server holds s_t's answer until then: a wrapper that waited first would hang)."""
    arrived = {t: threading.Event() for t in range(8)}
    env_steps = {"n": 0}
    stepped = threading.Condition()

    class CountingEnv(gym.Wrapper[Any, Any, Any, Any]):
        def step(self, action: Any) -> Any:
            out = self.env.step(action)
            with stepped:
                env_steps["n"] += 1
                stepped.notify_all()
            return out

    def before(t: int) -> bool:
        arrived[t].set()
        with stepped:
            return stepped.wait_for(lambda: env_steps["n"] >= t + 1, timeout=10)

    app = create_app(Settings(**app_settings))
    with LiveServer(StepGate(app, before)) as server:
        env = RemoteReward(CountingEnv(make_env("key")), "key-csc", url=server.url)
        local = LocalReward(make_env("key"), key_csc)
        env.reset(seed=0)
        local.reset(seed=0)
        assert arrived[0].wait(10)  # s_0 reached the server at reset, before any step
        for t in range(1, 6):
            _, reward, *_ = env.step(t % 5)
            _, expected, *_ = local.step(t % 5)
            assert reward == pytest.approx(expected, abs=1e-5)
            assert arrived[t].wait(10)  # s_t left as soon as the env produced it
        with stepped:  # let s_5's answer through, so that close() need not wait for it
            env_steps["n"] += 1
            stepped.notify_all()
        env.close()


@pytest.mark.parametrize("observe", ["h", "hc"])
def test_the_wrapper_recovers_a_lost_session_with_identical_rewards(
    observe: str, app, reward_client: RewardClient, key_csc: Path, rng: np.random.Generator
) -> None:
    actions = _actions(rng)
    env = RemoteReward(make_env("key"), "key-csc", client=reward_client, observe=observe)
    _, info = env.reset(seed=9)
    rewards, obs = [], []
    for k, action in enumerate(actions):
        if k == 40:
            assert app.delete(f"/v1/sessions/{env.session.id}").status_code == 200
        o, r, _, truncated, info = env.step(int(action))
        rewards.append(r)
        obs.append(o)
    assert truncated and info["spectator"].replays == 1
    local = LocalReward(make_env("key"), key_csc, observe=observe)
    l_obs, l_rewards, _ = run_episodes(local, [9], actions)
    np.testing.assert_allclose(rewards, l_rewards[0], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(np.stack(obs), l_obs[0][1:], atol=1e-5, rtol=1e-5)
    env.close()


def test_errors_reach_the_caller_of_step(app, reward_client: RewardClient) -> None:
    env = RemoteReward(make_env("key"), "key-csc", client=reward_client)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    env.step(0)
    env.session.state.keep_history = False  # no recovery: the loss must surface
    app.delete(f"/v1/sessions/{env.session.id}")
    with pytest.raises(SessionNotFound):  # raised by the step that needs the lost answer
        for _ in range(3):
            env.step(0)
    env.close()
