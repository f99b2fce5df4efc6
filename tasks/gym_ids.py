"""Gymnasium ids for the built-in environments: ``gymnasium.make("spectator/Key-v0")``.

Importing :mod:`spectator.tasks` registers them (as ``import ale_py`` registers Atari), so
``gymnasium.make("spectator.tasks:spectator/Key-v0")`` works without an import of its own.
Each id makes what :func:`~spectator.tasks.registry.make_env` makes for that task: the
environment paying the oracle's reward; keyword arguments pass through
(``gymnasium.make("spectator/Key-v0", append_hidden=True)`` appends the oracle's hidden
state, ``oracle_reward=False`` gives the rewardless environment).
"""

from __future__ import annotations

import gymnasium as gym

from spectator.tasks.registry import TASKS

__all__ = ["GYM_IDS", "register_envs"]

NAMESPACE = "spectator"
# Task name -> gymnasium id, for every task with an environment (the toy tasks are bags).
GYM_IDS: dict[str, str] = {
    name: f"{NAMESPACE}/{''.join(part.title() for part in name.split('_'))}-v0"
    for name, spec in TASKS.items()
    if spec.has_env
}


def register_envs() -> None:
    """Registers every id in :data:`GYM_IDS` with gymnasium (again is a no-op)."""
    for name, env_id in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="spectator.tasks.registry:make_env",
                kwargs={"name": name},
                disable_env_checker=False,
            )
