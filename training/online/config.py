"""What one online loop runs: :class:`LoopConfig`, checked by :meth:`LoopConfig.check`.

The defaults are a loop a person can start on a built-in 2D task and leave: a DQN agent of
50,000 environment steps (500 episodes of Key), 20 labels every 2,000 steps (20 episodes),
up to 1,000 labels, a retrain every 100 new labels, the agent saved every 5,000 steps.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from spectator.training.online.labellers import KINDS, Kind

__all__ = ["ALGOS", "ARCHS", "RESUMABLE_CHANGES", "LoopConfig", "LoopConfigError"]

ALGOS = ("dqn", "sac", "ppo")
ARCHS = ("csc", "ins", "emb", "isnn")
STRATEGIES = ("random", "disagreement", "hedged")
#: Options a restart may change (how long it runs, how often it saves, where it serves).
RESUMABLE_CHANGES = ("env_steps", "checkpoint_every", "server", "budget")
_TASK = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


class LoopConfigError(ValueError):
    """A loop configuration that cannot run (the message says which option and why)."""


@dataclass(frozen=True)
class LoopConfig:
    """One loop's settings (the command line's options, docs/guide/loop.md).

    Attributes:
        task: the task (a built-in one with an environment, or a user task with ``env_id``).
        directory: the loop's folder: state, status, agent, replay buffer, and (with its own
            server) the label store and the models.
        arch: the reward model's architecture.
        kind: the label form asked for: ``return``, ``preference`` or ``rating``.
        labeller: ``oracle``, ``callback`` (``callback_url``) or ``people``.
        noise: the oracle's noise model (``labellers.parse_noise``'s text).
        budget: most labels the loop asks for (people: most it waits for).
        labels_per_round: labels asked each round; ``label_every`` env steps between rounds.
        retrain_every: new labels before a retrain starts (the first one included).
        env_steps: the agent's training length, environment steps over all sub-envs.
        n_envs: sub-environments.
        algo: ``dqn`` / ``sac`` (off-policy: the replay buffer is relabelled when a version
            lands, unless ``relabel`` is False) or ``ppo``.
        strategy: ``GET /v1/queries``' strategy (``disagreement`` and ``hedged`` need a
            served ensemble of the task, ``query_model``).
        server: a running server's URL; ``None`` starts one for the loop.
        models_dir, label_store: what that server serves and stores (default: in
            ``directory``); with ``server`` they must be the server's own.
        retrain_epochs, retrain_batch_size: override the task recipe's; ``fine_tune``: start
            each retrain from the current version instead of afresh.
        tolerance: the gate's slack.
        checkpoint_every: env steps between saves of the agent, its buffer and the state.
        env_id: a gymnasium id for a user task (its observations must be a Box of D).
        return_fn: ``module:function`` giving a user task's true return (oracle labeller).
        sync_retrain: the agent waits while each retrain runs (a study's results then do not
            depend on how fast the machine trains); by default it keeps training.
        final_retrain: when the agent's steps are done, retrain once more on the labels that
            came since the last retrain (and wait for it), so that every label paid for is
            in the last model.
        loop_id: the stem of the episodes' ids (default: drawn at the first start).
        agent_options: settings passed to the SB3 algorithm (over :func:`make_agent`'s).
    """

    task: str
    directory: Path
    arch: str = "csc"
    kind: Kind = "return"
    labeller: Literal["oracle", "callback", "people"] = "oracle"
    noise: str | None = None
    callback_url: str | None = None
    budget: int = 1000
    labels_per_round: int = 20
    label_every: int = 2000
    retrain_every: int = 100
    env_steps: int = 50_000
    n_envs: int = 1
    algo: str = "dqn"
    relabel: bool = True
    strategy: str = "random"
    query_model: str | None = None
    server: str | None = None
    token: str | None = None
    models_dir: Path | None = None
    label_store: str | None = None
    retrain_epochs: int | None = None
    retrain_batch_size: int | None = None
    fine_tune: bool = False
    tolerance: float = 0.0
    checkpoint_every: int = 5000
    seed: int = 0
    learning_starts: int = 1000
    env_id: str | None = None
    return_fn: str | None = None
    sync_retrain: bool = False
    final_retrain: bool = True
    loop_id: str | None = None
    agent_options: dict[str, Any] = field(default_factory=dict)

    @property
    def model(self) -> str:
        return f"{self.task}-{self.arch}"

    def resolved_models_dir(self) -> Path:
        return self.models_dir or self.directory / "models"

    def resolved_label_store(self) -> str:
        return self.label_store or f"sqlite:///{(self.directory / 'labels.sqlite').resolve()}"

    def check(self) -> None:
        """Raises :class:`LoopConfigError` naming the first option that cannot work."""
        from spectator.tasks.registry import TASKS

        def fail(message: str) -> None:
            raise LoopConfigError(message)

        if not _TASK.match(self.task):
            fail(f"--task {self.task!r}: a task name is lower-case letters, digits and _")
        builtin = TASKS.get(self.task)
        if builtin is not None and not builtin.has_env:
            fail(f"--task {self.task}: a toy bag task has no environment for an agent to act in")
        if self.arch not in ARCHS:
            fail(f"--arch {self.arch!r}: choose one of {', '.join(ARCHS)}")
        if self.kind not in KINDS:
            fail(f"--kind {self.kind!r}: choose one of {', '.join(KINDS)}")
        if self.algo not in ALGOS:
            fail(f"--algo {self.algo!r}: choose one of {', '.join(ALGOS)}")
        if self.strategy not in STRATEGIES:
            fail(f"--strategy {self.strategy!r}: choose one of {', '.join(STRATEGIES)}")
        if self.labeller == "callback" and not self.callback_url:
            fail("--labeller callback needs --callback URL (where each query is POSTed)")
        if self.labeller != "callback" and self.callback_url:
            fail("--callback URL is for --labeller callback")
        if self.labeller not in ("oracle", "callback", "people"):
            fail(f"--labeller {self.labeller!r}: choose oracle, callback or people")
        for name, value, least in (
            ("--budget", self.budget, 1),
            ("--labels-per-round", self.labels_per_round, 1),
            ("--label-every", self.label_every, 1),
            ("--retrain-every", self.retrain_every, 1),
            ("--env-steps", self.env_steps, 1),
            ("--n-envs", self.n_envs, 1),
            ("--checkpoint-every", self.checkpoint_every, 1),
            ("--learning-starts", self.learning_starts, 0),
        ):
            if value < least:
                fail(f"{name} {value}: must be at least {least}")
        if self.labels_per_round > 100:
            fail(f"--labels-per-round {self.labels_per_round}: GET /v1/queries gives at most 100")
        if self.retrain_every > self.budget:
            fail(
                f"--retrain-every {self.retrain_every} is above --budget {self.budget}: no "
                "retrain would ever start, so the agent would never get a reward model"
            )
        if self.tolerance < 0:
            fail(f"--tolerance {self.tolerance}: must not be negative")
        if self.algo == "sac" and builtin is not None and builtin.preset == "nav2d":
            fail(
                f"--algo sac needs continuous actions; {self.task} has 5 discrete actions: use dqn"
            )
        if self.server is None and (self.models_dir or self.label_store):
            fail(
                "--models and --labels name a running server's folders: give --server URL too "
                "(without --server the loop serves its own, in its directory)"
            )
        if self.server is not None and not self.server.startswith(("http://", "https://")):
            fail(f"--server {self.server!r}: give the server's http:// URL")
        if self.server is not None and (self.models_dir is None or self.label_store is None):
            fail(
                "--server URL needs --models DIR and --labels URL, the server's own: the loop "
                "publishes versions into its models folder and reads episodes from its store"
            )
        if self.labeller == "oracle":
            from spectator.training.online.labellers import parse_noise

            try:
                parse_noise(self.kind, self.noise)
            except ValueError as exc:
                fail(str(exc))

    def as_record(self) -> dict[str, Any]:
        """JSON-able, for the state file (a restart must find the same)."""
        record = asdict(self)
        record["directory"] = str(self.directory)
        record["models_dir"] = None if self.models_dir is None else str(self.models_dir)
        record.pop("token")
        return record
