"""Rewardless environments and their oracles (numpy and gymnasium only, never torch).

Holds:
- :class:`HiddenStateOracle`, :class:`OracleTrace`: the oracle interface, a pure state
  machine ``(hidden, state) -> (hidden', reward)`` with a scalar and a batch form.
- Toy bags (Early et al. 2022, appendix D.1): :class:`ToggleSwitchOracle`,
  :class:`PushSwitchOracle`, :class:`DialOracle`, :func:`toggle_switch_bags`,
  :func:`push_switch_bags`, :func:`dial_bags`.
- 2D navigation (appendix E.1): :class:`NavigationEnv`, :func:`nav_transition`, :class:`Rect`
  and the layout, :class:`TimerOracle`, :class:`MovingOracle`, :class:`KeyOracle`,
  :class:`ChargerOracle`.
- Lunar Lander (appendix E.1): :class:`LunarLanderOracle`, :func:`make_lunar_lander_env`,
  :class:`OffScreenOnlyTermination`.
- :class:`OracleReward`: a gymnasium wrapper paying the oracle's reward, optionally
  appending its hidden state to the observation.
- The registry: :data:`TASKS`, :data:`TASK_NAMES`, :class:`TaskSpec`, :func:`get_task`,
  :func:`make_oracle`, :func:`make_env`, :class:`UnknownTaskError`.
- Gymnasium ids, registered on import: :data:`GYM_IDS` (``spectator/Timer-v0``,
  ``spectator/Moving-v0``, ``spectator/Key-v0``, ``spectator/Charger-v0``,
  ``spectator/LunarLander-v0``), so ``gymnasium.make("spectator/Key-v0")`` works.
"""

from spectator.tasks.gym_ids import GYM_IDS, register_envs
from spectator.tasks.lunar_lander import LUNAR_OBS_NAMES, PAD_STEPS, LunarLanderOracle
from spectator.tasks.lunar_lander_env import (
    LUNAR_EPISODE_STEPS,
    LUNAR_LANDER_ID,
    OffScreenOnlyTermination,
    make_lunar_lander_env,
)
from spectator.tasks.nav_layout import CHARGE_ZONE_MAX_Y, KEY, SPAWN_BOXES, TREASURE, Rect
from spectator.tasks.nav_oracles import ChargerOracle, KeyOracle, MovingOracle, TimerOracle
from spectator.tasks.navigation import ACTION_NAMES, NavigationEnv, nav_transition, sample_spawn
from spectator.tasks.oracle import HiddenStateOracle, OracleTrace
from spectator.tasks.oracle_reward import OracleReward
from spectator.tasks.registry import (
    TASK_NAMES,
    TASKS,
    TaskSpec,
    UnknownTaskError,
    get_task,
    make_env,
    make_oracle,
)
from spectator.tasks.toy import (
    DialOracle,
    PushSwitchOracle,
    ToggleSwitchOracle,
    ToyBags,
    dial_bags,
    push_switch_bags,
    toggle_switch_bags,
)

__all__ = [
    "ACTION_NAMES",
    "CHARGE_ZONE_MAX_Y",
    "GYM_IDS",
    "KEY",
    "LUNAR_EPISODE_STEPS",
    "LUNAR_LANDER_ID",
    "LUNAR_OBS_NAMES",
    "PAD_STEPS",
    "SPAWN_BOXES",
    "TASKS",
    "TASK_NAMES",
    "TREASURE",
    "ChargerOracle",
    "DialOracle",
    "HiddenStateOracle",
    "KeyOracle",
    "LunarLanderOracle",
    "MovingOracle",
    "NavigationEnv",
    "OffScreenOnlyTermination",
    "OracleReward",
    "OracleTrace",
    "PushSwitchOracle",
    "Rect",
    "TaskSpec",
    "TimerOracle",
    "ToggleSwitchOracle",
    "ToyBags",
    "UnknownTaskError",
    "dial_bags",
    "get_task",
    "make_env",
    "make_lunar_lander_env",
    "make_oracle",
    "nav_transition",
    "push_switch_bags",
    "sample_spawn",
    "toggle_switch_bags",
]

register_envs()
