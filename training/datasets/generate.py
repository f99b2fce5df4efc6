"""One entry point that generates any task's dataset and records how it was made.

Holds :func:`generate_dataset` (toy bags, 2D random-action rollouts or scripted Lunar
Lander flights, by task), :func:`code_revision` and :func:`default_path`.

The metadata written with a dataset: task, bag count, seed, observation and hidden names,
the generator's configuration, the code revision (``git rev-parse HEAD``, ``"unknown"``
outside a checkout, plus whether the tree had uncommitted changes), the class histogram,
return statistics, how many trajectories were simulated and the wall time.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from spectator.tasks.lunar_lander_env import LUNAR_LANDER_ID
from spectator.tasks.navigation import NOISE_STD, STEP_SIZE
from spectator.tasks.registry import get_task, make_oracle
from spectator.tasks.toy import (
    CHANGE_PROB,
    MAX_BAG,
    MIN_BAG,
    ToyBags,
    dial_bags,
    push_switch_bags,
    toggle_switch_bags,
)
from spectator.training.datasets.dataset import FORMAT_VERSION, Dataset, GeneratedBags
from spectator.training.datasets.lunar_generation import generate_lunar_bags
from spectator.training.datasets.nav_generation import DEFAULT_BATCH, generate_nav_bags
from spectator.training.datasets.outcomes import OUTCOME_SPACES
from spectator.training.datasets.summary import class_histogram, return_statistics

__all__ = ["code_revision", "default_path", "generate_dataset"]

# The toy sets as the text of Early et al. 2022, appendix D.1 describes them, where that differs
# from the original data: (generator options, oracle options).
_TEXT_VARIANT: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "toggle_switch": ({"carry_over": False}, {}),
    "push_switch": ({}, {"pays_when": "off"}),
    "dial": ({}, {"reward": "product"}),
}


def default_path(task: str) -> Path:
    """Where ``spectator data generate TASK`` writes by default: ``data/<task>.npz``."""
    return Path("data") / f"{get_task(task).name}.npz"


def code_revision() -> tuple[str, bool]:
    """``(commit, dirty)`` of the checkout this code runs from, or ``("unknown", False)``."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        # --no-optional-locks: never take the index lock, so a concurrent commit is safe.
        cmd = ["git", "--no-optional-locks", *args]
        done = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=10, check=True)
        return done.stdout.strip()

    try:
        return git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def _toy_bags(
    task: str, n_bags: int, rng: np.random.Generator, text_variant: bool
) -> tuple[GeneratedBags, dict[str, Any]]:
    bag_options, oracle_options = _TEXT_VARIANT[task] if text_variant else ({}, {})
    makers: dict[str, Callable[..., ToyBags]] = {
        "toggle_switch": toggle_switch_bags,
        "push_switch": push_switch_bags,
        "dial": dial_bags,
    }
    make_bags = makers[task]
    bags = make_bags(n_bags, rng, **bag_options)
    oracle = make_oracle(task, **oracle_options)
    trace = oracle.run_batch(bags.observations, bags.lengths)
    config = {
        "kind": "toy_bags",
        "variant": (
            "text (Early et al. 2022, appendix D.1)"
            if text_variant
            else "data (original generator)"
        ),
        "options": {**bag_options, **oracle_options},
        "bag_length": [MIN_BAG, MAX_BAG],
        "change_prob": CHANGE_PROB,
    }
    generated = GeneratedBags(
        observations=bags.observations,
        rewards=trace.rewards.astype(np.float32),
        hidden=trace.hidden.astype(np.float32),
        lengths=bags.lengths,
        outcomes=np.zeros(n_bags, dtype=np.int64),
        tried=n_bags,
    )
    return generated, config


def generate_dataset(
    task: str,
    n_bags: int | None = None,
    *,
    seed: int = 0,
    text_variant: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> Dataset:
    """Generates the dataset of ``task`` (deterministic for a given seed).

    Args:
        task: a task name (see ``spectator.tasks.TASK_NAMES``).
        n_bags: bags to generate; the paper's size when omitted (5000, Lunar Lander 9762).
        seed: seeds the single random generator everything is drawn from.
        text_variant: toy tasks only: follow the appendix D.1 text instead of the original data.
        on_progress: called with ``(bags kept, trajectories simulated so far)`` as it goes.
    """
    spec = get_task(task)
    n = spec.default_bags if n_bags is None else n_bags
    if n < 1:
        raise ValueError(f"the number of bags must be positive, got {n}")
    if text_variant and spec.preset != "toy":
        raise ValueError(f"text_variant applies to the toy tasks only, not {task}")
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    config: dict[str, Any]
    if spec.preset == "toy":
        bags, config = _toy_bags(task, n, rng, text_variant)
        if on_progress is not None:
            on_progress(n, n)
    elif spec.preset == "nav2d":
        bags = generate_nav_bags(task, n, rng, on_progress=on_progress)
        config = {
            "kind": "random_actions",
            "batch_size": DEFAULT_BATCH,
            "step_size": STEP_SIZE,
            "noise_std": NOISE_STD,
            "episode_steps": spec.max_steps,
        }
    else:
        bags = generate_lunar_bags(n, rng, on_progress=on_progress)
        config = {
            "kind": "scripted_pilots",
            "env_id": LUNAR_LANDER_ID,
            "episode_steps": spec.max_steps,
            "pilot": "spectator.training.datasets.lunar_controller.sample_plan",
        }
    space = OUTCOME_SPACES.get(task)
    if space is not None:
        caps = space.caps(n)
        config["outcome_axes"] = list(space.axes)
        config["cap_fractions"] = sorted(set(space.cap_fractions))
        config["caps"] = sorted({int(c) for c in caps})
    revision, dirty = code_revision()
    metadata: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "task": task,
        "n_bags": n,
        "seed": seed,
        "obs_names": list(spec.obs_names),
        "hidden_names": list(make_oracle(task).hidden_names),
        "generator": config,
        "code_revision": revision,
        "code_dirty": dirty,
        "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "trajectories_simulated": bags.tried,
        "wall_time_s": round(time.perf_counter() - started, 2),
    }
    dataset = Dataset.from_bags(task, bags, metadata)
    metadata["class_histogram"] = class_histogram(dataset)
    metadata["return_statistics"] = return_statistics(dataset)
    return Dataset.from_bags(task, bags, metadata)
