"""``python -m experiments.rl``: train RL agents on a task's oracle or learnt reward, judged
by the oracle."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["app", "rl"]

REWARD_HELP = (
    "oracle (oracle reward, its hidden state appended), oracle-no-hidden (oracle reward, raw "
    "state), or a learnt model: csc, ins, emb, isnn (its reward, its h appended)."
)


def rl(
    task: Annotated[str, typer.Option(help="timer, moving, key, charger or lunar_lander.")],
    reward: Annotated[str, typer.Option(help=REWARD_HELP)] = "csc",
    via: Annotated[
        str,
        typer.Option(help="Where a learnt reward runs: local (in-process) or http (the service)."),
    ] = "local",
    url: Annotated[
        str | None,
        typer.Option(help="The service's URL with --via http (default: $SPECTATOR_URL or :8000)."),
    ] = None,
    model: Annotated[
        str | None, typer.Option(help="Served model name with --via http (default TASK-REWARD).")
    ] = None,
    observe: Annotated[
        str,
        typer.Option(
            help=(
                "What a learnt reward appends to the observation: h (the LSTM hidden state, "
                "as the paper), hc (h and the cell state c, the model's whole recurrent "
                "state) or htc (h and tanh(c): the same state, bounded like h). Runs with "
                "hc or htc go to OUT/<task>/<reward>-<observe>-<via>/."
            )
        ),
    ] = "h",
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            help="Checkpoint with --via local (default: the shipped TASK-REWARD).", dir_okay=False
        ),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(min=1, help="Training episodes (default: 400 on 2D tasks, 800 on lunar)."),
    ] = None,
    seeds: Annotated[int, typer.Option(min=1, help="Runs, with seeds FIRST_SEED, +1, ….")] = 3,
    first_seed: Annotated[int, typer.Option(min=0, help="Seed of the first run.")] = 0,
    train_freq: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Env steps between gradient steps (default 1, as in the paper; a speed knob).",
        ),
    ] = None,
    normalize_obs: Annotated[
        bool,
        typer.Option(
            help=(
                "Standardise each observation feature by its running mean and variance "
                "(SB3's VecNormalize; not the paper's setting). Recorded in summary.json; "
                "give such runs their own --out."
            )
        ),
    ] = False,
    hidden: Annotated[
        str,
        typer.Option(
            help="With an ensemble --checkpoint (--via local): append every member's h (all, "
            "as served) or member 0's alone (first); runs of 'first' go to <source>-first."
        ),
    ] = "all",
    out: Annotated[Path, typer.Option(help="Runs go to OUT/<task>/<source>/sNN/.")] = Path(
        "runs/rl"
    ),
    quiet: Annotated[bool, typer.Option(help="Only the summary lines.")] = False,
) -> None:
    """Train DQN (2D tasks) or SAC (Lunar Lander) with the settings of Early et al. 2022,
    appendix F, one run per seed.

    Every episode's ORACLE return is logged to OUT/<task>/<source>/sNN/episodes.csv whatever
    reward the agent learns from; summary.json is written last, and finished runs are
    skipped, so rerunning resumes a sweep. Prints each run's final oracle return (mean of
    its last 50 episodes) and the mean ± SEM over seeds.
    """
    from experiments.rl.rl_cli import RLServiceError, RLUsageError, run_rl

    try:
        run_rl(
            task=task,
            reward=reward,
            via=via,
            url=url,
            model=model,
            observe=observe,
            checkpoint=checkpoint,
            episodes=episodes,
            seeds=seeds,
            first_seed=first_seed,
            train_freq=train_freq,
            normalize_obs=normalize_obs,
            hidden=hidden,
            out=out,
            progress=not quiet,
        )
    except RLUsageError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    except RLServiceError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None


app = typer.Typer(
    name="python -m experiments.rl",
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
app.command()(rl)
