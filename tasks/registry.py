"""The task names other packages use, and what each task needs to be trained and served.

Holds :class:`TaskSpec`, :data:`TASKS` (``toggle_switch``, ``push_switch``, ``dial``,
``timer``, ``moving``, ``key``, ``charger``, ``lunar_lander``), :data:`TASK_NAMES`,
:func:`get_task`, :func:`make_oracle`, :func:`make_env` and :class:`UnknownTaskError`.

The names are a contract: a served model is called ``<task>-<arch>`` (``key-csc``,
``lunar_lander-emb``, ``push_switch-ins``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

import gymnasium as gym

from spectator.tasks.lunar_lander import LUNAR_OBS_NAMES, LunarLanderOracle
from spectator.tasks.lunar_lander_env import LUNAR_EPISODE_STEPS, make_lunar_lander_env
from spectator.tasks.nav_oracles import ChargerOracle, KeyOracle, MovingOracle, TimerOracle
from spectator.tasks.navigation import EPISODE_STEPS, NavigationEnv
from spectator.tasks.oracle import HiddenStateOracle
from spectator.tasks.oracle_reward import OracleReward
from spectator.tasks.toy import MAX_BAG, DialOracle, PushSwitchOracle, ToggleSwitchOracle

__all__ = [
    "TASKS",
    "TASK_NAMES",
    "PresetName",
    "TaskSpec",
    "UnknownTaskError",
    "get_task",
    "make_env",
    "make_oracle",
]

PresetName = Literal["toy", "nav2d", "lunar"]
NormaliserName = Literal["zscore", "minmax"]


class UnknownTaskError(ValueError):
    """A task name that is not in :data:`TASKS`."""


@dataclass(frozen=True)
class TaskSpec:
    """What the rest of Spectator needs to know about one task.

    Attributes:
        name: the task name (the first half of a served model's name).
        preset: the model size preset (``spectator.models.PRESETS``): ``toy``, ``nav2d`` or
        ``lunar``.
        obs_names: one name per observation feature.
        normaliser: input normalisation fitted on the training split: ``zscore`` for the toy
            and 2D tasks (Early et al. 2022, appendix E.3), ``minmax`` to [−0.5, 0.5] for Lunar
            Lander (appendix E.4).
        label_scale: labels are divided by this in training and predictions multiplied by it
            when served (100 for Lunar Lander, appendix E.4; 1 elsewhere).
        max_steps: the longest bag (trajectory) of the task.
        default_bags: the dataset size the paper used.
        has_env: whether the task has an environment (the toy tasks are bags only).
        summary: one line for people.
    """

    name: str
    preset: PresetName
    obs_names: tuple[str, ...]
    normaliser: NormaliserName
    label_scale: float
    max_steps: int
    default_bags: int
    has_env: bool
    summary: str

    @property
    def obs_dim(self) -> int:
        """The length of an observation."""
        return len(self.obs_names)


def _toy(name: str, obs: tuple[str, ...], summary: str) -> TaskSpec:
    return TaskSpec(name, "toy", obs, "zscore", 1.0, MAX_BAG, 5000, False, summary)


def _nav(name: str, summary: str) -> TaskSpec:
    return TaskSpec(name, "nav2d", ("x", "y"), "zscore", 1.0, EPISODE_STEPS, 5000, True, summary)


TASKS: Mapping[str, TaskSpec] = MappingProxyType(
    {
        "toggle_switch": _toy(
            "toggle_switch", ("switch", "value"), "toy: reward = switch · v (Markovian)"
        ),
        "push_switch": _toy(
            "push_switch", ("push", "value"), "toy: a push flips a hidden switch that pays v"
        ),
        "dial": _toy("dial", ("move", "value"), "toy: a hidden dial moved by m pays d + v"),
        "timer": _nav("timer", "2D: the treasure pays −1 up to step 50, +1 after"),
        "moving": _nav("moving", "2D: the treasure slides left and right"),
        "key": _nav("key", "2D: the treasure pays only after the key is picked up"),
        "charger": _nav("charger", "2D: the treasure pays the charge banked at y <= 0.3"),
        "lunar_lander": TaskSpec(
            "lunar_lander",
            "lunar",
            LUNAR_OBS_NAMES,
            "minmax",
            100.0,
            LUNAR_EPISODE_STEPS,
            9762,
            True,
            "Lunar Lander: land on the pad for 50 steps, then take off and hover",
        ),
    }
)
TASK_NAMES: tuple[str, ...] = tuple(TASKS)

_ORACLES: Mapping[str, Callable[..., HiddenStateOracle]] = {
    "toggle_switch": ToggleSwitchOracle,
    "push_switch": PushSwitchOracle,
    "dial": DialOracle,
    "timer": TimerOracle,
    "moving": MovingOracle,
    "key": KeyOracle,
    "charger": ChargerOracle,
    "lunar_lander": LunarLanderOracle,
}


def get_task(name: str) -> TaskSpec:
    """The spec of task ``name``; raises :class:`UnknownTaskError` listing the known names."""
    try:
        return TASKS[name]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {name!r}: choose one of {', '.join(TASK_NAMES)}"
        ) from None


def make_oracle(name: str, **options: Any) -> HiddenStateOracle:
    """A fresh oracle for task ``name``; ``options`` go to its constructor.

    Only the toy oracles take options: ``push_switch`` ``pays_when="on"|"off"`` and
    ``dial`` ``reward="sum"|"product"``.
    """
    get_task(name)
    return _ORACLES[name](**options)


def make_env(
    name: str, *, oracle_reward: bool = True, append_hidden: bool = False
) -> gym.Env[Any, Any]:
    """The task's environment, by default wrapped in
    :class:`~spectator.tasks.oracle_reward.OracleReward`.

    Args:
        name: a task with an environment (not a toy task).
        oracle_reward: replace the (absent) environment reward with the oracle's.
        append_hidden: with ``oracle_reward``, append the oracle's hidden state to the
            observation (the paper's "oracle" baseline; without it, "oracle without
            hidden state").
    """
    spec = get_task(name)
    if not spec.has_env:
        raise ValueError(f"the {name} task is a toy bag dataset and has no environment")
    env: gym.Env[Any, Any] = make_lunar_lander_env() if spec.preset == "lunar" else NavigationEnv()
    if not oracle_reward:
        if append_hidden:
            raise ValueError("append_hidden needs oracle_reward=True")
        return env
    return OracleReward(env, make_oracle(name), append_hidden=append_hidden)
