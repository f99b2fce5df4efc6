"""The map of a built-in 2D navigation task, as numbers a page can draw:
:func:`task_layout` (``GET /v1/tasks/{name}/layout``).

The zones are the ones the oracles score (Early et al. 2022, appendix E.1;
:mod:`spectator.tasks.nav_layout`), read from the task package rather than restated, so the
page draws exactly the boxes that pay. Moving's treasure moves: its left edge at every step
of an episode comes from running the oracle, whose hidden state it is. Tasks that are not a
walk in the unit square (the toy bags, Lunar Lander, user tasks) have no map: their episodes
are drawn as features over time only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from spectator.tasks import CHARGE_ZONE_MAX_Y, KEY, SPAWN_BOXES, TREASURE, Rect
from spectator.tasks.nav_layout import MOVING_TREASURE_WIDTH
from spectator.tasks.navigation import EPISODE_STEPS
from spectator.tasks.registry import make_oracle

__all__ = ["NAV_TASKS", "task_layout"]

#: The built-in tasks whose observations are a position [x, y] in [0, 1]².
NAV_TASKS = ("timer", "moving", "key", "charger")

_HOW = {
    "timer": "the treasure pays −1 until step 50, +1 after",
    "moving": "the treasure moves left and right at 0.02 a step",
    "key": "the treasure pays only once the key has been picked up",
    "charger": "the treasure pays the charge banked below y = 0.3",
}


def _zone(name: str, kind: str, rect: Rect) -> dict[str, Any]:
    return {"name": name, "kind": kind, "rect": [rect.x0, rect.y0, rect.x1, rect.y1]}


def _moving_treasure(steps: int) -> list[float]:
    """The treasure's left edge after each of ``steps`` steps (it moves whatever the agent
    does: the oracle's hidden state does not depend on the position)."""
    trace = make_oracle("moving").run(np.zeros((steps, 2)))
    return [round(float(v), 6) for v in trace.hidden[:, 0]]


def task_layout(task: str) -> dict[str, Any] | None:
    """The map of ``task``: ``extent`` ``[x0, x1, y0, y1]``, ``zones`` (each ``name``,
    ``kind`` and ``rect`` ``[x0, y0, x1, y1]``) and, for Moving, ``treasure_left`` (one left
    edge per step, the treasure ``treasure_width`` wide); None for a task without one."""
    if task not in NAV_TASKS:
        return None
    zones = [
        _zone(f"spawn {side}", "spawn", box)
        for side, box in zip(("left", "right"), SPAWN_BOXES, strict=True)
    ]
    if task == "key":
        zones.append(_zone("key", "key", KEY))
    if task == "charger":
        zones.append(_zone("charge zone", "charge", Rect(0.0, 0.0, 1.0, CHARGE_ZONE_MAX_Y)))
    layout: dict[str, Any] = {
        "task": task,
        "x": 0,
        "y": 1,
        "extent": [0.0, 1.0, 0.0, 1.0],
        "zones": zones,
        "note": _HOW[task],
    }
    if task == "moving":
        layout["treasure_left"] = _moving_treasure(EPISODE_STEPS)
        layout["treasure_width"] = MOVING_TREASURE_WIDTH
        layout["treasure_y"] = [TREASURE.y0, TREASURE.y1]
    else:
        zones.append(_zone("treasure", "treasure", TREASURE))
    return layout
