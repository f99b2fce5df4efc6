"""``spectator probe``: what a reward model has learnt, as pictures (Early et al. 2022, appendix G).

Holds :func:`reward_maps` and :func:`hidden_probes` (the arrays) and :func:`write_probes`
(the PNGs). For each context prefix (:data:`spectator.tasks.probe_paths.CONTEXTS`) the model is
streamed through the prefix, then asked for the next step's reward at every point of a grid
over the plane; for each scripted probe trajectory the 2-d hidden state is drawn step by
step beside the model's and the oracle's rewards.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from spectator.models import MILRewardModel, load_checkpoint
from spectator.tasks.probe_paths import CONTEXTS, PROBES
from spectator.tasks.registry import make_oracle

__all__ = ["hidden_probes", "reward_maps", "write_probes"]

GRID = 41


def _grid_states(
    task: str, prefix: NDArray[np.float32]
) -> tuple[NDArray[np.float32], tuple[float, float, float, float]]:
    """(GRID², D) next observations over the plane, and the plot extent."""
    if task == "lunar_lander":
        xs, ys = np.linspace(-1.0, 1.0, GRID), np.linspace(-0.1, 1.5, GRID)
        extent = (-1.0, 1.0, -0.1, 1.5)
    else:
        xs = ys = np.linspace(0.0, 1.0, GRID)
        extent = (0.0, 1.0, 0.0, 1.0)
    gx, gy = np.meshgrid(xs, ys)  # GRID,GRID
    states = np.repeat(prefix[-1:], GRID * GRID, axis=0).copy()
    states[:, 0], states[:, 1] = gx.ravel(), gy.ravel()
    if task == "lunar_lander":
        states[:, 6:] = 0.0  # airborne everywhere on the map
    return states.astype(np.float32), extent


def reward_maps(
    model: MILRewardModel, task: str
) -> dict[str, tuple[NDArray[np.float32], tuple[float, float, float, float]]]:
    """Context name → (GRID, GRID) predicted reward for the step after the prefix."""
    maps = {}
    with torch.inference_mode():
        for name, make in CONTEXTS[task].items():
            prefix = make()
            state = model.initial_state(1)
            for t in range(len(prefix)):
                _, state = model.step(torch.from_numpy(prefix[t : t + 1]), state)
            grid, extent = _grid_states(task, prefix)
            n = len(grid)
            expanded = type(state)(*(s.expand(n, *s.shape[1:]).contiguous() for s in state))
            rewards, _ = model.step(torch.from_numpy(grid), expanded)
            maps[name] = (rewards.numpy().reshape(GRID, GRID), extent)
    return maps


def hidden_probes(model: MILRewardModel, task: str) -> dict[str, dict[str, NDArray[np.float64]]]:
    """Probe name → positions, model hidden states and rewards, oracle rewards."""
    oracle = make_oracle(task)
    out = {}
    for name, make in PROBES[task].items():
        states = make()
        [pred] = model.predict([states])
        out[name] = {
            "states": states.astype(np.float64),
            "hidden": pred.hidden.astype(np.float64),
            "reward": pred.rewards.astype(np.float64),
            "oracle": np.asarray(oracle.run(states).rewards, dtype=np.float64),
        }
    return out


def write_probes(task: str, checkpoint: Path, out: Path) -> list[Path]:
    """Writes ``<name>-rewards.png`` and ``<name>-hidden.png`` under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ckpt = load_checkpoint(checkpoint)
    model, name = ckpt.model, ckpt.name
    if model.hidden_size != 2:
        raise ValueError(
            f"{name} has no 2-d hidden state to probe (architecture {model.config.arch})"
        )
    out.mkdir(parents=True, exist_ok=True)
    written = []

    maps = reward_maps(model, task)
    fig, axes = plt.subplots(1, len(maps), figsize=(4 * len(maps), 3.6), dpi=100, squeeze=False)
    vmax = max(float(np.abs(m).max()) for m, _ in maps.values()) or 1.0
    for ax, (context, (grid, extent)) in zip(axes[0], maps.items(), strict=True):
        im = ax.imshow(grid, origin="lower", extent=extent, cmap="RdBu", vmin=-vmax, vmax=vmax)
        ax.set_title(context)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.colorbar(im, ax=axes[0].tolist(), label="predicted reward")
    fig.suptitle(f"{name}: predicted reward for the next step")
    path = out / f"{name}-rewards.png"
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    written.append(path)

    probes = hidden_probes(model, task)
    fig, axes = plt.subplots(2, len(probes), figsize=(3.6 * len(probes), 6.4), dpi=100)
    for k, (probe, data) in enumerate(probes.items()):
        h = data["hidden"]
        ax = axes[0, k]
        sc = ax.scatter(h[:, 0], h[:, 1], c=np.arange(len(h)), cmap="viridis", s=8)
        ax.plot(h[:, 0], h[:, 1], lw=0.5, color="grey")
        ax.set_title(probe)
        ax.set_xlabel("h₁")
        ax.set_ylabel("h₂")
        ax = axes[1, k]
        ax.plot(data["oracle"], label="oracle", color="black", lw=1)
        ax.plot(data["reward"], label="model", color="tab:red", lw=1)
        ax.set_xlabel("step")
        ax.set_ylabel("reward")
        ax.legend(fontsize=7)
    fig.colorbar(sc, ax=axes[0].tolist(), label="step")
    fig.suptitle(f"{name}: hidden state (top) and rewards (bottom) along probe trajectories")
    path = out / f"{name}-hidden.png"
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    return written
