"""Scripted, goal-directed Lunar Lander pilots that stand in for the paper's SAC agents.

Holds :class:`Leg` and :class:`LanderPlan` (an episode's flight as a list of legs, each
flown until its condition holds), :class:`ScriptedPilot` (flies a plan, one action per
step), :func:`track_point` (the flight law) and :func:`sample_plan` (a random plan aimed
at one of the nine realisable outcome classes of Early et al. 2022, appendix E.2).

The flight law is gymnasium's ``heuristic`` lander generalised to a target point: tilt
towards the target's x (at most 0.4 rad) and throttle towards its y. The main engine only
fires above half power, so a hovering lander settles about 0.12 below the height it is
told to hold (:data:`HOVER_SAG`). Timings measured with this law, which the plans use to
aim at short stays (2 × 15 episodes, action noise 0 and 0.3): from holding y ≈ 0.1 over
the pad to both legs down, 25–55 steps; from holding just below the hover zone to
entering it, 19–33 steps. Gaussian action noise with a per-episode standard deviation in
[0, 0.3] makes every episode different.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from spectator.tasks.lunar_lander import HOVER_X, HOVER_Y, PAD_HALF_WIDTH, PAD_STEPS
from spectator.tasks.lunar_lander_env import LUNAR_EPISODE_STEPS

__all__ = [
    "HOVER_SAG",
    "LanderPlan",
    "Leg",
    "ScriptedPilot",
    "Until",
    "sample_plan",
    "track_point",
]

HOVER_SAG = 0.12
Until = Literal["step", "leg_steps", "pad_steps", "zone_steps", "end"]
_T = LUNAR_EPISODE_STEPS
_ENTER_ZONE = 30  # "just below the zone" to inside it: 19–33 measured; aim late so most get in
_TOUCH_DOWN = 40  # typical steps from holding low over the pad to both legs down (25–55)


def _clip(v: float) -> float:
    return min(max(v, -1.0), 1.0)


def track_point(
    state: NDArray[np.float32], x_target: float, y_target: float
) -> tuple[float, float]:
    """Main and side throttle that steer towards ``(x_target, y_target)``, each in [−1, 1]."""
    x, y, vx, vy, angle, spin = (float(v) for v in state[:6])
    angle_target = min(max((x - x_target) * 0.5 + vx, -0.4), 0.4)
    angle_todo = (angle_target - angle) * 0.5 - spin
    hover_todo = (y_target - y) * 0.5 - vy * 0.5
    return _clip(hover_todo * 20.0 - 1.0), _clip(-angle_todo * 20.0)


@dataclass(frozen=True)
class Leg:
    """Fly ``action`` until ``until`` reaches ``count``.

    Attributes:
        action: ``hold`` the point ``(x, y)``; ``land`` at ``x`` (gymnasium's descent, engine
            cut once a leg touches, then resting).
        x: target x.
        y: target height for ``hold``.
        until: ``step`` (the episode step reaches ``count``), ``leg_steps`` (this leg has
            lasted ``count`` steps), ``pad_steps`` (``count`` steps on the pad so far),
            ``zone_steps`` (``count`` steps in the hover zone during this leg), or ``end``.
        count: the threshold of ``until``.
    """

    action: Literal["hold", "land"]
    x: float = 0.0
    y: float = 0.0
    until: Until = "end"
    count: int = 0


@dataclass(frozen=True)
class LanderPlan:
    """What one episode's pilot does: ``legs`` in order, with throttle noise ``noise_std``."""

    target_class: int
    legs: tuple[Leg, ...]
    noise_std: float


class ScriptedPilot:
    """Flies a :class:`LanderPlan`; call :meth:`act` once per step, in order."""

    def __init__(self, plan: LanderPlan, rng: np.random.Generator) -> None:
        if not plan.legs:
            raise ValueError("a plan needs at least one leg")
        self.plan = plan
        self.rng = rng
        self.t = 0
        self.leg = 0
        self.leg_start = 0
        self.pad_steps = 0
        self.zone_steps = 0

    def act(self, state: NDArray[np.float32]) -> NDArray[np.float32]:
        """The action for ``state``: ``[main, side]`` float32 in [−1, 1]²."""
        x, y = float(state[0]), float(state[1])
        both_down = state[6] > 0.5 and state[7] > 0.5
        self.pad_steps += int(both_down and abs(x) <= PAD_HALF_WIDTH)
        in_zone = HOVER_X[0] <= x <= HOVER_X[1] and HOVER_Y[0] <= y <= HOVER_Y[1]
        self.zone_steps += int(in_zone)
        while self.leg < len(self.plan.legs) - 1 and self._done(self.plan.legs[self.leg]):
            self.leg += 1
            self.leg_start, self.zone_steps = self.t, int(in_zone)
        main, side = self._fly(self.plan.legs[self.leg], state)
        if self.plan.noise_std > 0:
            main += float(self.rng.normal(0.0, self.plan.noise_std))
            side += float(self.rng.normal(0.0, self.plan.noise_std))
        self.t += 1
        return np.array([_clip(main), _clip(side)], dtype=np.float32)

    def _done(self, leg: Leg) -> bool:
        if leg.until == "step":
            return self.t >= leg.count
        if leg.until == "leg_steps":
            return self.t - self.leg_start >= leg.count
        if leg.until == "pad_steps":
            return self.pad_steps >= leg.count
        if leg.until == "zone_steps":
            return self.zone_steps >= leg.count
        return False

    @staticmethod
    def _fly(leg: Leg, s: NDArray[np.float32]) -> tuple[float, float]:
        if leg.action == "hold":
            return track_point(s, leg.x, leg.y)
        if s[6] > 0.5 or s[7] > 0.5:  # gymnasium's rule after contact: only brake the fall
            return _clip(-float(s[3]) * 10.0 - 1.0), 0.0
        return track_point(s, leg.x, 0.55 * abs(float(s[0]) - leg.x))


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _side(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _zone_hold(rng: np.random.Generator) -> Leg:
    """Hold a point inside the hover zone ([0.75, 1.25] once the sag is allowed for)."""
    return Leg("hold", _u(rng, -0.3, 0.3), _u(rng, 0.9, 1.3))


def _low_hold(rng: np.random.Generator) -> Leg:
    """Hold a point below the zone for ever, or leave the screen low; never crosses the zone."""
    if rng.random() < 0.7:
        return Leg("hold", _u(rng, -0.4, 0.4), _u(rng, 0.35, 0.8))
    return Leg("hold", _side(rng) * 1.6, _u(rng, 0.35, 0.7))


def _late_zone_entry(rng: np.random.Generator) -> tuple[Leg, Leg]:
    """Wait just below the zone, then rise into it so that 1–19 steps remain."""
    enter_at = _T - int(rng.integers(1, 20)) - _ENTER_ZONE
    return Leg("hold", _u(rng, -0.3, 0.3), 0.77, "step", enter_at), _zone_hold(rng)


def sample_plan(rng: np.random.Generator, target_class: int) -> LanderPlan:
    """A random plan aimed at ``target_class``, a flat index of ``(pad_bin, take_off, hover_bin)``.

    The outcome is only aimed at; the episode is classified afterwards, and a plan that
    misses lands in another class.
    """
    pad_bin, take_off, hover_bin = (int(i) for i in np.unravel_index(target_class, (3, 2, 3)))
    noise = _u(rng, 0.0, 0.3)
    legs: list[Leg] = []
    if rng.random() < 0.5:  # a detour before anything else
        legs.append(
            Leg("hold", _u(rng, -0.5, 0.5), _u(rng, 0.5, 1.4), "step", int(rng.integers(1, 60)))
        )
    if pad_bin == 0:
        kind = int(rng.integers(3))
        if kind == 0:  # hold a point for ever
            legs.append(Leg("hold", _u(rng, -0.8, 0.8), _u(rng, 0.3, 1.6)))
        elif kind == 1:  # land beside the pad
            legs.append(Leg("land", _side(rng) * _u(rng, 0.35, 0.8)))
        else:  # wander, then leave the screen
            legs.append(
                Leg(
                    "hold",
                    _u(rng, -0.6, 0.6),
                    _u(rng, 0.3, 1.4),
                    "leg_steps",
                    int(rng.integers(0, 400)),
                )
            )
            legs.append(Leg("hold", _side(rng) * 1.6, _u(rng, 0.2, 1.4)))
    elif pad_bin == 1 and not take_off:
        if rng.random() < 0.5:  # hold low over the pad and touch down with 1–49 steps left
            down_at = _T - int(rng.integers(10, 41)) - _TOUCH_DOWN
            legs.append(Leg("hold", _u(rng, -0.1, 0.1), _u(rng, 0.2, 0.3), "step", down_at))
            legs.append(Leg("land", 0.0))
        else:  # sit on the pad briefly, hop off it below y = 0.2 and land beside it
            legs.append(Leg("land", 0.0, 0.0, "pad_steps", int(rng.integers(1, PAD_STEPS))))
            beside = _side(rng) * _u(rng, 0.3, 0.45)
            legs.append(Leg("hold", beside, 0.22, "leg_steps", int(rng.integers(30, 60))))
            legs.append(Leg("land", beside))
    else:
        # A late zone entry needs the take-off well before it (landing takes 130–200 steps).
        long_stay = 150 if hover_bin == 1 else 250
        low, high = (1, PAD_STEPS) if pad_bin == 1 else (PAD_STEPS, long_stay)
        stay = int(rng.integers(low, high))
        if not take_off:
            legs.append(Leg("land", 0.0))
        else:
            legs.append(Leg("land", 0.0, 0.0, "pad_steps", stay))
            if hover_bin == 0:
                legs.append(_low_hold(rng))
            elif hover_bin == 1:
                legs.extend(_late_zone_entry(rng))
            elif rng.random() < 0.5:
                legs.append(_zone_hold(rng))
            else:
                zone = _zone_hold(rng)
                legs.append(Leg("hold", zone.x, zone.y, "zone_steps", int(rng.integers(20, 300))))
                legs.append(_low_hold(rng))
    return LanderPlan(target_class=int(target_class), legs=tuple(legs), noise_std=noise)
