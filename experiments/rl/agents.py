"""The RL agents of the paper's experiments (Early et al. 2022, appendix F), built on the
agents of stable-baselines3.

Holds :class:`DoubleDQN` (SB3's DQN with the double Q-learning target, which SB3 lacks),
:class:`SplitLRSAC` (SAC with separate actor and critic learning rates), the settings
:class:`DQNSettings` and :class:`SACSettings` (defaults: Early et al. 2022, appendix F), and
the factories :func:`make_dqn` and :func:`make_sac`.

Early et al. 2022, appendix F: value networks with ReLU, updated every step on batches of
128, γ = 0.99, Adam with lr 1e-3, Polyak averaging of the target with τ = 5e-3 per step. 2D
tasks: DQN, 400 episodes, buffer 5e4, layers 256-128-64, ε linear from 1 to 0.05 over the
first 200 episodes, double Q. Lunar Lander: SAC 256-256, α = 0.2, buffer 1e5, policy lr 1e-4.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import update_learning_rate

__all__ = [
    "DQNSettings",
    "DoubleDQN",
    "SACSettings",
    "SplitLRSAC",
    "make_dqn",
    "make_sac",
]


class DoubleDQN(DQN):
    """DQN whose TD target evaluates the *online* network's greedy action with the target net.

    SB3's ``DQN`` bootstraps from ``max_a Q_target(s', a)``; double Q-learning (van Hasselt et al.
    2016; Early et al. 2022, appendix F) uses ``Q_target(s', argmax_a Q_online(s', a))``, which
    removes the max operator's over-estimation. Everything else (Huber loss, clipping the gradient's
    global norm to ``max_grad_norm``, n-step discounts, Polyak target updates in ``_on_step``) is
    SB3's. (The paper's code clamps each gradient element to ±1 instead; on Timer, seed 0, that
    reached −0.1 where norm clipping reached 13.2.)

    Example:
        >>> from spectator.tasks.registry import make_env
        >>> model = DoubleDQN("MlpPolicy", make_env("key"), learning_starts=10, seed=0)
        >>> model = model.learn(200)
    """

    def td_target(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """``r + γ (1 − done) Q_target(s', argmax_a Q_online(s', a))``, shape ``(B, 1)``."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_online = self.q_net(replay_data.next_observations)  # (B, A)
            next_actions = next_online.argmax(dim=1, keepdim=True)  # (B, 1)
            next_target = self.q_net_target(replay_data.next_observations)  # (B, A)
            next_q = th.gather(next_target, dim=1, index=next_actions)  # (B, 1)
            target: th.Tensor = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q
        return target

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses = []
        for _ in range(gradient_steps):
            assert self.replay_buffer is not None
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            target_q = self.td_target(replay_data)
            current_q = self.q_net(replay_data.observations)  # (B, A)
            current_q = th.gather(current_q, dim=1, index=replay_data.actions.long())  # (B, 1)
            loss = F.smooth_l1_loss(current_q, target_q)
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))


class SplitLRSAC(SAC):
    """SAC with the actor on its own learning rate (Early et al. 2022, appendix F: the
    policy's 1e-4, the critic's 1e-3).

    SB3's SAC sets every optimiser to one ``learning_rate`` at each update; here the
    critic (and an entropy optimiser, if any) follow ``learning_rate`` and the actor
    ``actor_learning_rate``.
    """

    def __init__(self, *args: Any, actor_learning_rate: float = 1e-4, **kwargs: Any) -> None:
        self.actor_learning_rate = actor_learning_rate
        super().__init__(*args, **kwargs)

    def _update_learning_rate(
        self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer
    ) -> None:
        super()._update_learning_rate(optimizers)
        update_learning_rate(self.actor.optimizer, self.actor_learning_rate)
        self.logger.record("train/actor_learning_rate", self.actor_learning_rate)


@dataclass(frozen=True)
class DQNSettings:
    """DQN hyper-parameters; the defaults are the 2D tasks' settings of Early et al. 2022,
    appendix F.

    ``exploration_fraction`` is the share of *all* training steps over which ε decays:
    0.5 of 400 fixed-length episodes is the first 200. ``timeout_is_terminal``: the
    100-step limit ends the return (no bootstrapping past it), as in the paper's code,
    whose gym ``TimeLimit`` set ``done``; SB3 would otherwise bootstrap through
    truncation, which with the Timer's step count in the observation asks the network
    for values at step counts it never acts in (Timer, seed 0: final oracle return 0.1
    that way, 13.2 without). Updates start once a batch is in the buffer
    (``learning_starts`` = 128), as in the paper's code. ``normalize_obs`` (ours, off by
    default) standardises every observation feature by its running mean and variance (SB3's
    ``VecNormalize``; the replay buffer keeps raw observations and normalises each batch
    with the current statistics).
    """

    net_arch: tuple[int, ...] = (256, 128, 64)
    buffer_size: int = 50_000
    batch_size: int = 128
    learning_rate: float = 1e-3
    gamma: float = 0.99
    tau: float = 5e-3
    target_update_interval: int = 1
    train_freq: int = 1
    gradient_steps: int = 1
    learning_starts: int = 128
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    exploration_fraction: float = 0.5
    timeout_is_terminal: bool = True
    normalize_obs: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass(frozen=True)
class SACSettings:
    """SAC hyper-parameters; the defaults are Lunar Lander's settings of Early et al. 2022,
    appendix F.

    ``train_freq`` > 1 (with as many gradient steps per update as ``gradient_steps``) is
    a speed knob for this CPU, not the paper's setting (which trains every step).
    """

    net_arch: tuple[int, ...] = (256, 256)
    buffer_size: int = 100_000
    batch_size: int = 128
    learning_rate: float = 1e-3
    actor_learning_rate: float = 1e-4
    gamma: float = 0.99
    tau: float = 5e-3
    ent_coef: float = 0.2
    train_freq: int = 1
    gradient_steps: int = 1
    learning_starts: int = 128
    timeout_is_terminal: bool = True
    normalize_obs: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def make_dqn(env: gym.Env[Any, Any], seed: int, settings: DQNSettings | None = None) -> DoubleDQN:
    """A :class:`DoubleDQN` on ``env``, seeded, with ``settings`` (by default those of Early
    et al. 2022, appendix F)."""
    s = settings or DQNSettings()
    return DoubleDQN(
        "MlpPolicy",
        env,
        learning_rate=s.learning_rate,
        buffer_size=s.buffer_size,
        learning_starts=s.learning_starts,
        batch_size=s.batch_size,
        tau=s.tau,
        gamma=s.gamma,
        train_freq=s.train_freq,
        gradient_steps=s.gradient_steps,
        target_update_interval=s.target_update_interval,
        exploration_fraction=s.exploration_fraction,
        exploration_initial_eps=s.exploration_initial_eps,
        exploration_final_eps=s.exploration_final_eps,
        replay_buffer_kwargs={"handle_timeout_termination": not s.timeout_is_terminal},
        policy_kwargs={"net_arch": list(s.net_arch), "activation_fn": th.nn.ReLU},
        seed=seed,
        device="cpu",
        verbose=0,
    )


def make_sac(env: gym.Env[Any, Any], seed: int, settings: SACSettings | None = None) -> SplitLRSAC:
    """A :class:`SplitLRSAC` on ``env``, seeded, with ``settings`` (by default those of Early
    et al. 2022, appendix F)."""
    s = settings or SACSettings()
    return SplitLRSAC(
        "MlpPolicy",
        env,
        learning_rate=s.learning_rate,
        actor_learning_rate=s.actor_learning_rate,
        buffer_size=s.buffer_size,
        learning_starts=s.learning_starts,
        batch_size=s.batch_size,
        tau=s.tau,
        gamma=s.gamma,
        ent_coef=s.ent_coef,
        train_freq=s.train_freq,
        gradient_steps=s.gradient_steps,
        replay_buffer_kwargs={"handle_timeout_termination": not s.timeout_is_terminal},
        policy_kwargs={"net_arch": list(s.net_arch), "activation_fn": th.nn.ReLU},
        seed=seed,
        device="cpu",
        verbose=0,
    )
