"""What ``python -m experiments.rl`` does: validate its options, run each seed, print the results.

Holds :func:`run_rl` and :class:`RLUsageError` (a mistake the user can fix; the command
prints it and exits with status 2).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import typer

from experiments.rl.agents import DQNSettings, SACSettings
from experiments.rl.experiment import (
    FINAL_EPISODES,
    HIDDEN_CHOICES,
    LEARNT_REWARDS,
    REWARD_SOURCES,
    FinishedRunConflictError,
    RLRunSpec,
    RunFinishedError,
    default_checkpoint,
    run_experiment,
)
from experiments.rl.oracle_monitor import EpisodeRecord
from spectator.client import SpectatorError
from spectator.client.wire import check_observe
from spectator.tasks.registry import TASKS, UnknownTaskError, get_task

__all__ = ["RLServiceError", "RLUsageError", "run_rl"]

ENV_TASKS = tuple(name for name, spec in TASKS.items() if spec.has_env)


class RLUsageError(ValueError):
    """Options that cannot make a run, with what to change."""


class RLServiceError(RuntimeError):
    """The reward service could not be used (unreachable, unknown model, an error)."""


def _validate(task: str, reward: str, via: str, observe: str, checkpoint: Path | None) -> None:
    try:
        spec = get_task(task)
    except UnknownTaskError as exc:
        raise RLUsageError(str(exc)) from None
    if not spec.has_env:
        raise RLUsageError(
            f"the {task} task is a toy bag dataset with no environment: choose one of "
            f"{', '.join(ENV_TASKS)}"
        )
    if reward not in REWARD_SOURCES:
        raise RLUsageError(f"unknown reward {reward!r}: choose one of {', '.join(REWARD_SOURCES)}")
    if via not in ("local", "http"):
        raise RLUsageError(f"--via must be local or http, got {via!r}")
    try:
        check_observe(observe)
    except ValueError as exc:
        raise RLUsageError(f"--{exc}") from None
    if observe != "h" and reward not in LEARNT_REWARDS:
        raise RLUsageError(
            f"--observe {observe} is for a learnt reward; the {reward} source appends the "
            "oracle's own hidden state (or none)"
        )
    if reward in LEARNT_REWARDS and via == "local":
        if checkpoint is not None and not checkpoint.is_file():
            raise RLUsageError(f"no checkpoint at {checkpoint}")
        if checkpoint is None:
            try:
                default_checkpoint(task, reward)
            except FileNotFoundError as exc:
                raise RLUsageError(str(exc)) from None


def _progress(seed: int, every: int) -> Any:
    def report(episode: EpisodeRecord) -> None:
        if (episode.episode + 1) % every == 0:
            rate = episode.env_steps / episode.seconds if episode.seconds > 0 else 0.0
            typer.echo(
                f"  seed {seed} episode {episode.episode + 1}: oracle return "
                f"{episode.oracle_return:.1f}, agent return {episode.agent_return:.1f}, "
                f"{rate:.0f} env-steps/s",
                err=True,
            )

    return report


def run_rl(
    *,
    task: str,
    reward: str,
    via: str,
    url: str | None,
    model: str | None,
    checkpoint: Path | None,
    episodes: int | None,
    observe: str = "h",
    seeds: int,
    first_seed: int,
    train_freq: int | None,
    out: Path,
    progress: bool,
    normalize_obs: bool = False,
    hidden: str = "all",
) -> list[dict[str, Any]]:
    """Runs (or skips, if finished) seeds ``first_seed … first_seed + seeds − 1``."""
    _validate(task, reward, via, observe, checkpoint)
    if hidden not in HIDDEN_CHOICES:
        raise RLUsageError(f"--hidden must be all or first, got {hidden!r}")
    if hidden == "first" and (via != "local" or reward not in LEARNT_REWARDS):
        raise RLUsageError("--hidden first picks one member of a learnt ensemble: --via local")
    if hidden == "first":
        from spectator.models import EnsembleRewardModel, load_checkpoint

        path = checkpoint or default_checkpoint(task, reward)
        if not isinstance(load_checkpoint(path).model, EnsembleRewardModel):
            raise RLUsageError(f"--hidden first needs an ensemble checkpoint; {path} is one model")
    # Options that both agents' settings share.
    shared: dict[str, Any] = {"normalize_obs": normalize_obs}
    if train_freq is not None:
        shared["train_freq"] = train_freq
    dqn, sac = replace(DQNSettings(), **shared), replace(SACSettings(), **shared)
    summaries = []
    for seed in range(first_seed, first_seed + seeds):
        spec = RLRunSpec(
            task=task,
            reward=reward,
            seed=seed,
            out=out,
            episodes=episodes,
            via=via,  # type: ignore[arg-type]  # validated above
            url=url,
            model=model,
            observe=check_observe(observe),
            checkpoint=checkpoint,
            hidden=hidden,  # type: ignore[arg-type]  # validated above
            dqn=dqn,
            sac=sac,
        )
        every = max(1, spec.n_episodes // 20)
        try:
            summary = run_experiment(spec, on_episode=_progress(seed, every) if progress else None)
        except SpectatorError as exc:
            raise RLServiceError(f"the reward service failed: {exc}") from exc
        except FinishedRunConflictError as exc:
            raise RLUsageError(f"{exc}: give runs with other settings their own --out") from None
        except RunFinishedError as finished:
            summary = finished.summary
            typer.echo(f"skipped {spec.directory} (finished)")
        else:
            typer.echo(
                f"{spec.directory}: final oracle return {summary['final_oracle_return']:.2f} "
                f"(last {FINAL_EPISODES} episodes), {summary['env_steps_per_s']:.0f} env-steps/s"
            )
        summaries.append(summary)
    finals = np.array([s["final_oracle_return"] for s in summaries])
    sem = finals.std(ddof=1) / np.sqrt(len(finals)) if len(finals) > 1 else 0.0
    typer.echo(
        f"{task} {summaries[0]['source']}: final oracle return {finals.mean():.2f} ± {sem:.2f} "
        f"(mean ± SEM over {len(finals)} seeds)"
    )
    return summaries
