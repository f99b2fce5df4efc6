"""``spectator loop``: an agent and its reward model learning together, from few labels.

The library entry point is :func:`spectator.training.online.run_loop`; this verb builds its
:class:`~spectator.training.online.LoopConfig` from the options, prints progress, and maps
a configuration that cannot run to exit status 2 with its message.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["loop"]

NOISE_HELP = (
    "The oracle labeller's noise. Returns: none, gaussian[:SD[,REL]] (N(0, (SD + REL·|R|)²) "
    "added; default 1, 0.05), permute[:P] (each label of a round swapped with another's with "
    "probability P, Early et al. 2022 §4.4). Preferences: none (the higher return wins) or "
    "bt:T (Bradley-Terry, P(a≻b) = σ((Ra−Rb)/T)). Ratings: none or jitter:SD (thresholds "
    "jittered by N(0, SD²) per rating)."
)


def loop(
    task: Annotated[
        str,
        typer.Option(
            help="The task: key, charger, timer, moving, lunar_lander, or your own with --env."
        ),
    ],
    dir: Annotated[
        Path,
        typer.Option(
            "--dir",
            help="The loop's folder: state.json, status.jsonl, episodes.jsonl, checkpoints/ "
            "(the agent and its replay buffer; with the loop's own server, labels.sqlite and "
            "models/ too). "
            "Run again with the same folder to resume.",
        ),
    ],
    arch: Annotated[str, typer.Option(help="Reward model: csc, ins, emb or isnn.")] = "csc",
    kind: Annotated[
        str, typer.Option(help="Labels asked for: return, preference or rating.")
    ] = "return",
    labeller: Annotated[
        str,
        typer.Option(
            help="oracle (the task's true return through --noise), callback (POST each query "
            "to --callback URL) or people (wait for labels in the store: the /ui page, the API)."
        ),
    ] = "oracle",
    noise: Annotated[str | None, typer.Option(help=NOISE_HELP)] = None,
    callback: Annotated[
        str | None, typer.Option(help="With --labeller callback: the URL each query is POSTed to.")
    ] = None,
    budget: Annotated[int, typer.Option(help="Most labels the loop asks for.")] = 1000,
    labels_per_round: Annotated[int, typer.Option(help="Labels asked each round (≤ 100).")] = 20,
    label_every: Annotated[
        int, typer.Option(help="Environment steps between labelling rounds (the rate).")
    ] = 2000,
    retrain_every: Annotated[
        int, typer.Option(help="New labels before each retrain (the first one included).")
    ] = 100,
    env_steps: Annotated[int, typer.Option(help="The agent's training length.")] = 50_000,
    n_envs: Annotated[int, typer.Option(help="Sub-environments stepped together.")] = 1,
    algo: Annotated[str, typer.Option(help="dqn, sac (continuous actions) or ppo.")] = "dqn",
    relabel: Annotated[
        bool,
        typer.Option(
            help="When a version lands, rescore an off-policy agent's replay buffer with it "
            "(rewards and appended h) through POST /v1/rewards."
        ),
    ] = True,
    strategy: Annotated[
        str,
        typer.Option(
            help="GET /v1/queries' strategy: random, disagreement, or hedged (half by "
            "disagreement, half drawn; both need a served ensemble of the task, --query-model)."
        ),
    ] = "random",
    query_model: Annotated[
        str | None, typer.Option(help="The ensemble that scores queries (disagreement).")
    ] = None,
    server: Annotated[
        str | None,
        typer.Option(
            help="A running server's URL; then --models and --labels must be its own. Without "
            "it the loop serves its own on 127.0.0.1 and a free port."
        ),
    ] = None,
    models: Annotated[
        Path | None, typer.Option(help="With --server: the folder it serves (versions go there).")
    ] = None,
    labels: Annotated[
        str | None, typer.Option(help="With --server: its label store URL (SPECTATOR_LABEL_STORE).")
    ] = None,
    token: Annotated[
        str | None, typer.Option(envvar="SPECTATOR_TOKEN", help="Bearer token for the server.")
    ] = None,
    retrain_epochs: Annotated[
        int | None, typer.Option(help="Override the recipe's epoch limit for each retrain.")
    ] = None,
    retrain_batch_size: Annotated[
        int | None, typer.Option(help="Override the recipe's batch size for each retrain.")
    ] = None,
    fine_tune: Annotated[
        bool,
        typer.Option(help="Fine-tune the current version at each retrain instead of afresh."),
    ] = False,
    tolerance: Annotated[float, typer.Option(help="Slack of the retrain's gate.")] = 0.0,
    sync_retrain: Annotated[
        bool,
        typer.Option(
            help="The agent waits while each retrain runs (results independent of the "
            "machine's speed, for studies); by default it keeps training."
        ),
    ] = False,
    final_retrain: Annotated[
        bool,
        typer.Option(help="At the end, retrain once more on the labels since the last retrain."),
    ] = True,
    checkpoint_every: Annotated[
        int, typer.Option(help="Environment steps between saves of agent, buffer and state.")
    ] = 5000,
    learning_starts: Annotated[
        int, typer.Option(help="Off-policy: the least steps before gradient steps begin.")
    ] = 1000,
    seed: Annotated[int, typer.Option(help="Seed of the agent, the queries and the noise.")] = 0,
    env: Annotated[
        str | None, typer.Option("--env", help="A user task's gymnasium id (a Box observation).")
    ] = None,
    return_fn: Annotated[
        str | None,
        typer.Option(help="A user task's true return, module:function(observations) -> float."),
    ] = None,
    quiet: Annotated[bool, typer.Option(help="No progress lines.")] = False,
) -> None:
    """Train an agent on a served reward model while its episodes are labelled and the model
    is retrained under it (docs/guide/loop.md).

    The agent (SB3) trains through the service: the served reward, the model's hidden state
    appended. Its episodes are stored in the label store; every --label-every steps the
    labeller labels up to --labels-per-round of what GET /v1/queries proposes, until
    --budget; every --retrain-every new labels a gated retrain runs in the background
    (returns: the test return MSE of the labels' split; preferences and ratings: its order
    accuracy); a version that passes is published, the server reloads, new episodes start on
    it while running ones finish on theirs, and a DQN/SAC replay buffer is relabelled with it.

    Before the first version there is no reward: DQN/SAC act at random without learning
    (their episodes are the first labelled), PPO sees reward 0.

    Killed, run it again with the same --dir (and options) to resume: no label is lost or
    asked twice; the agent and its replay buffer come back from their last save. Progress
    is written to DIR/status.jsonl (one JSON record per event).
    """
    from spectator.client import SpectatorError
    from spectator.training.online import LoopConfig, LoopConfigError, run_loop

    try:
        config = LoopConfig(
            task=task,
            directory=dir,
            arch=arch,
            kind=kind,  # type: ignore[arg-type]
            labeller=labeller,  # type: ignore[arg-type]
            noise=noise,
            callback_url=callback,
            budget=budget,
            labels_per_round=labels_per_round,
            label_every=label_every,
            retrain_every=retrain_every,
            env_steps=env_steps,
            n_envs=n_envs,
            algo=algo,
            relabel=relabel,
            strategy=strategy,
            query_model=query_model,
            server=server,
            token=token,
            models_dir=models,
            label_store=labels,
            retrain_epochs=retrain_epochs,
            retrain_batch_size=retrain_batch_size,
            fine_tune=fine_tune,
            tolerance=tolerance,
            sync_retrain=sync_retrain,
            final_retrain=final_retrain,
            checkpoint_every=checkpoint_every,
            learning_starts=learning_starts,
            seed=seed,
            env_id=env,
            return_fn=return_fn,
        )
        config.check()
        summary = run_loop(config, echo=None if quiet else typer.echo)
    except LoopConfigError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    except (RuntimeError, ValueError, SpectatorError) as exc:
        # A labeller's bad answer, a server that went away, a retrain that cannot start...
        typer.secho(
            f"error: {exc}\nThe loop's state is saved in {dir}: run the same command again to "
            "resume.",
            fg=typer.colors.RED,
            err=True,
        )
        raise typer.Exit(1) from None
    shown = "-" if summary.final_return is None else f"{summary.final_return:.2f}"
    typer.echo(
        f"done: {summary.env_steps:,} steps, {summary.episodes} episodes, {summary.labels} "
        f"labels, versions {summary.versions or 'none'}, return of the last episodes {shown} "
        f"({summary.directory / 'status.jsonl'})"
    )
