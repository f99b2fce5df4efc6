"""The RL agents: the double-Q target on a fixed batch, and the settings of Early et al. 2022,
appendix F."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from experiments.rl.agents import DoubleDQN, DQNSettings, SACSettings, make_dqn, make_sac
from spectator.tasks.registry import make_env


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    # As a run does (run_experiment trains on one torch thread); two threads on a busy two-core
    # machine made a handful of SAC updates take seconds.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model_with_distinct_target() -> tuple[DoubleDQN, ReplayBufferSamples]:
    model = make_dqn(make_env("key", append_hidden=True), seed=0)
    with torch.no_grad():  # a target network that disagrees with the online one
        for p in model.q_net_target.parameters():
            p.add_(torch.randn_like(p) * 0.5)
    g = torch.Generator().manual_seed(3)
    batch = 64
    obs = torch.rand(batch, 3, generator=g)
    samples = ReplayBufferSamples(
        observations=obs,
        actions=torch.randint(0, 5, (batch, 1), generator=g),
        next_observations=torch.rand(batch, 3, generator=g),
        dones=(torch.rand(batch, 1, generator=g) < 0.2).float(),
        rewards=torch.randn(batch, 1, generator=g),
    )
    return model, samples


def _hand_double_target(model: DoubleDQN, s: ReplayBufferSamples) -> torch.Tensor:
    with torch.no_grad():
        online = model.q_net(s.next_observations).numpy()
        target = model.q_net_target(s.next_observations).numpy()
    best = online.argmax(axis=1)
    bootstrap = target[np.arange(len(best)), best][:, None]
    y = s.rewards.numpy() + (1 - s.dones.numpy()) * 0.99 * bootstrap
    return torch.from_numpy(y.astype(np.float32))


def test_the_td_target_evaluates_the_online_argmax_with_the_target_net() -> None:
    model, samples = _model_with_distinct_target()
    expected = _hand_double_target(model, samples)
    torch.testing.assert_close(model.td_target(samples), expected)
    with torch.no_grad():  # SB3's own target (max over the target net) differs on this batch
        vanilla = (
            samples.rewards
            + (1 - samples.dones)
            * 0.99
            * model.q_net_target(samples.next_observations).max(dim=1, keepdim=True).values
        )
    assert not torch.allclose(vanilla, expected)


def test_train_minimises_the_double_q_loss(monkeypatch: pytest.MonkeyPatch) -> None:
    model, samples = _model_with_distinct_target()
    model.set_logger(configure(None, []))
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *_a, **_k: samples)
    with torch.no_grad():
        q = model.q_net(samples.observations).gather(1, samples.actions)
    expected = F.smooth_l1_loss(q, _hand_double_target(model, samples)).item()
    before = [p.clone() for p in model.q_net.parameters()]
    model.train(gradient_steps=1, batch_size=64)
    logged = model.logger.name_to_value["train/loss"]
    assert logged == pytest.approx(expected, rel=1e-6)
    after = list(model.q_net.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


def test_dqn_follows_seed_f() -> None:
    model = make_dqn(make_env("timer", append_hidden=True), seed=0)
    linears = [m for m in model.q_net.q_net if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [256, 128, 64, 5]
    assert any(isinstance(m, torch.nn.ReLU) for m in model.q_net.q_net)
    assert (model.buffer_size, model.batch_size, model.gamma, model.tau) == (
        50_000,
        128,
        0.99,
        5e-3,
    )
    assert model.target_update_interval == 1
    assert model.learning_starts == 128
    # The 100-step limit ends the return, as the paper's gym TimeLimit did (no bootstrap).
    assert model.replay_buffer.handle_timeout_termination is False
    assert model.train_freq.frequency == 1
    assert model.policy.optimizer.param_groups[0]["lr"] == 1e-3
    # ε over the fraction of training left: 1 at the start, 0.05 from half-way (episode 200
    # of 400) on, linear in between.
    schedule = model.exploration_schedule
    assert schedule(1.0) == pytest.approx(1.0)
    assert schedule(0.75) == pytest.approx(0.525)
    assert schedule(0.5) == pytest.approx(0.05)
    assert schedule(0.1) == pytest.approx(0.05)


def test_sac_keeps_separate_actor_and_critic_learning_rates() -> None:
    settings = replace(SACSettings(), learning_starts=10, batch_size=8, buffer_size=100)
    model = make_sac(make_env("lunar_lander", append_hidden=True), 0, settings)
    model.learn(20)
    assert model.actor.optimizer.param_groups[0]["lr"] == 1e-4
    assert model.critic.optimizer.param_groups[0]["lr"] == 1e-3
    assert float(model.ent_coef_tensor) == pytest.approx(0.2)
    assert [m.out_features for m in model.actor.latent_pi if isinstance(m, torch.nn.Linear)] == [
        256,
        256,
    ]


def test_dqn_settings_record_as_json_types() -> None:
    settings = DQNSettings().as_dict()
    assert settings["net_arch"] == [256, 128, 64]
    assert settings["exploration_fraction"] == 0.5
