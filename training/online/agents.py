"""The loop's agent: an SB3 algorithm on the loop's environment, saved and restored with its
replay buffer, and what it does before a reward model exists.

:func:`make_agent` builds DQN (the 2D tasks; Early et al. 2022, appendix F's sizes: layers
256-128-64, batches of 128, lr 1e-3, γ 0.99, Polyak τ 5e-3 every step, ε from 1 to 0.05
over the first half of training), SAC (continuous actions) or PPO (SB3's defaults). The
off-policy ones store their transitions in an
:class:`~spectator.training.online.replay.EpisodeReplayBuffer`, so the loop can relabel them
when a version lands.

**Cold start.** Before the first version is published there is no reward to optimise, so
:func:`hold_learning` keeps an off-policy agent acting uniformly at random without a
gradient step (SB3's ``learning_starts``: random actions until then); its episodes are what
the first labels are asked about (the paper's offline data were random-policy episodes too),
and its transitions, scored 0 with h = 0, are relabelled by the first version and train the
agent from then on (:func:`release_learning`). PPO, which has no such switch, learns from a
reward of 0 (its advantages are then 0, so its policy barely moves from its near-uniform
start) until the first version.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from spectator.training.online.replay import EpisodeReplayBuffer

__all__ = ["HOLD", "agent_class", "hold_learning", "make_agent", "release_learning"]

#: ``learning_starts`` while no model exists: never reached.
HOLD = 10**15


def agent_class(algo: str) -> type[BaseAlgorithm]:
    from stable_baselines3 import DQN, PPO, SAC

    classes: dict[str, type[BaseAlgorithm]] = {"dqn": DQN, "sac": SAC, "ppo": PPO}
    return classes[algo]


def make_agent(
    algo: str,
    venv: VecEnv,
    *,
    raw_dim: int,
    env_steps: int,
    seed: int,
    cls: type[BaseAlgorithm] | None = None,
    **overrides: Any,
) -> BaseAlgorithm:
    """A new agent of ``algo`` (module docstring) on ``venv``; ``overrides`` win (their
    ``replay_buffer_kwargs`` are merged with the buffer's own ``raw_dim``)."""
    cls = cls or agent_class(algo)
    options: dict[str, Any]
    if algo == "dqn":
        options = {
            "learning_rate": 1e-3,
            "buffer_size": min(50_000, max(env_steps, 1000)),
            "batch_size": 128,
            "gamma": 0.99,
            "tau": 5e-3,
            "train_freq": 1,
            "gradient_steps": 1,
            "target_update_interval": 1,
            "exploration_fraction": 0.5,
            "exploration_initial_eps": 1.0,
            "exploration_final_eps": 0.05,
            "policy_kwargs": {"net_arch": [256, 128, 64]},
        }
    elif algo == "sac":
        options = {"buffer_size": min(100_000, max(env_steps, 1000)), "batch_size": 128}
    else:
        options = {}
    buffer_kwargs = dict(overrides.pop("replay_buffer_kwargs", None) or {})
    options.update(overrides)
    if issubclass(cls, OffPolicyAlgorithm):
        options["replay_buffer_class"] = EpisodeReplayBuffer
        options["replay_buffer_kwargs"] = {**buffer_kwargs, "raw_dim": raw_dim}
    return cls("MlpPolicy", venv, seed=seed, verbose=0, **options)


def hold_learning(agent: BaseAlgorithm) -> None:
    """Random actions, no gradient steps, until :func:`release_learning` (off-policy only)."""
    if isinstance(agent, OffPolicyAlgorithm):
        agent.learning_starts = HOLD


def release_learning(agent: BaseAlgorithm, learning_starts: int) -> None:
    """The agent acts by its policy and learns, from ``learning_starts`` steps on (or now)."""
    if isinstance(agent, OffPolicyAlgorithm) and agent.learning_starts == HOLD:
        agent.learning_starts = max(learning_starts, agent.num_timesteps)
