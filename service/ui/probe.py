"""Live probes of a served model (Early et al. 2022, appendix G), as numbers:
:func:`probe_model` (``GET /v1/models/{name}/probe``, drawn by the page at ``/ui``).

The same two pictures ``spectator probe`` draws as PNGs (:mod:`spectator.training.probing`),
from the same scripted paths (:mod:`spectator.tasks.probe_paths`), computed on the served
version with the service's own maths (:class:`~spectator.service.served_model.ServedModel`):

- **reward maps**: for each context prefix, the model is streamed through the prefix, then
  asked for the next step's reward at every point of a 41 × 41 grid over the plane (the
  prefix's last state elsewhere; Lunar Lander's legs off the ground), all grid points from
  the one state in one (GRID², D) step; an ensemble adds the members' std at each point;
- **hidden-state trajectories**: each scripted probe trajectory scored whole (as
  ``POST /v1/rewards`` scores it), with its hidden state per step, the model's rewards and
  the oracle's.

Any architecture and hidden size is answered (the page draws the first two hidden units of
each member); only tasks with scripted probes have them (the 2D tasks and Lunar Lander). The
work is a few hundred model steps: the route runs it in the large-request thread.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from spectator.models import EnsemblePrediction, Prediction
from spectator.service.problem import ProblemError
from spectator.service.served_model import F32, ServedModel
from spectator.tasks.probe_paths import CONTEXTS, PROBES
from spectator.tasks.registry import make_oracle

__all__ = ["GRID", "probe_model"]

#: Grid points per axis of a reward map (as ``spectator probe`` draws them).
GRID = 41


def _extent(task: str) -> tuple[float, float, float, float]:
    if task == "lunar_lander":
        return (-1.0, 1.0, -0.1, 1.5)
    return (0.0, 1.0, 0.0, 1.0)


def _grid_states(task: str, prefix: F32) -> F32:
    """(GRID², D) next observations over the plane, row-major from the lowest y."""
    x0, x1, y0, y1 = _extent(task)
    gx, gy = np.meshgrid(np.linspace(x0, x1, GRID), np.linspace(y0, y1, GRID))  # GRID,GRID
    states = np.repeat(prefix[-1:], GRID * GRID, axis=0).astype(np.float32)
    states[:, 0], states[:, 1] = gx.ravel(), gy.ravel()
    if task == "lunar_lander":
        states[:, 6:] = 0.0  # airborne everywhere on the map
    return states


def _reward_map(served: ServedModel, task: str, prefix: F32) -> dict[str, Any]:
    h, c, prev = served.stepper.initial_state(1)
    for t in range(len(prefix)):
        _, _, h, c, prev = served.step_with_std(prefix[t : t + 1], h, c, prev)  # 1,D
    grid = _grid_states(task, prefix)
    n = len(grid)
    tiled = [np.repeat(s, n, axis=0) for s in (h, c, prev)]  # n,H / n,H / n
    rewards, std, *_ = served.step_with_std(grid, *tiled)
    out: dict[str, Any] = {
        "rewards": np.ascontiguousarray(rewards.reshape(GRID, GRID)),  # [y][x], lowest y first
        "prefix_steps": len(prefix),
    }
    if std is not None:
        out["reward_std"] = np.ascontiguousarray(std.reshape(GRID, GRID))
    return out


def probe_model(served: ServedModel, task: str) -> dict[str, Any]:
    """The reward maps and hidden-state trajectories of ``served`` on ``task``'s probes.

    Raises:
        ProblemError: 422 ``no-probes`` when ``task`` has no scripted probes.
    """
    if task not in PROBES:
        raise ProblemError(
            "no-probes",
            f"{served.name} is a model of task {task!r}, which has no scripted probes: probes "
            f"exist for {', '.join(PROBES)}",
            task=task,
        )
    if served.obs_dim != PROBES[task][next(iter(PROBES[task]))]().shape[1]:
        raise ProblemError(
            "no-probes",
            f"{served.name} observes {served.obs_dim} features, not the {task} task's: its "
            "probes cannot be fed to it",
            task=task,
        )
    contexts = [
        {"name": name, **_reward_map(served, task, make())} for name, make in CONTEXTS[task].items()
    ]
    oracle = make_oracle(task)
    names = list(PROBES[task])
    states = [PROBES[task][name]() for name in names]
    predictions: Sequence[Prediction | EnsemblePrediction] = served.score(states)
    probes = []
    for name, s, p in zip(names, states, predictions, strict=True):
        probe: dict[str, Any] = {
            "name": name,
            "states": np.ascontiguousarray(s[:, :2]),  # T,2: the position drawn
            "hidden": np.ascontiguousarray(p.hidden),  # T,H (K·H for an ensemble)
            "rewards": np.ascontiguousarray(p.rewards),
            "oracle": np.asarray(oracle.run(s).rewards, np.float32),
        }
        if isinstance(p, EnsemblePrediction):
            probe["reward_std"] = np.ascontiguousarray(p.reward_std)
        probes.append(probe)
    x0, x1, y0, y1 = _extent(task)
    return {
        "model": served.name,
        "version": served.version,
        "task": task,
        "hidden_size": served.hidden_size,
        "members": served.members,
        "grid": GRID,
        "extent": [x0, x1, y0, y1],
        "contexts": contexts,
        "probes": probes,
    }
