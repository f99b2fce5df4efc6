"""One RL run: a task's environment, a reward source, an agent, and the oracle's verdict.

Holds :data:`REWARD_SOURCES`, :class:`RLRunSpec`, :func:`run_dir`, :func:`is_finished`,
:func:`make_reward_env`, :func:`standardised_env`, :func:`final_return`,
:func:`run_experiment`, :class:`RunFinishedError` and :class:`FinishedRunConflictError`.

Reward sources (Early et al. 2022, appendix F): ``oracle`` (the oracle's reward, its hidden
state appended to the observation), ``oracle-no-hidden`` (the oracle's reward, the raw state
only), and the four learnt models ``csc``, ``ins``, ``emb``, ``isnn`` (the model's reward,
its hidden state h appended) run in-process (``via="local"``:
``spectator.training.LocalReward``) or served over HTTP (``via="http"``:
``spectator.client.RemoteReward``). The 2D tasks train
:class:`~experiments.rl.agents.DoubleDQN`, Lunar Lander
:class:`~experiments.rl.agents.SplitLRSAC`.

A run's directory ``<out>/<task>/<source>/s<seed>`` (``<source>`` is the reward, with
``-local`` or ``-http`` for learnt ones) holds ``episodes.csv`` (one row per episode,
written as episodes finish) and ``summary.json`` (written last, atomically: a run is
finished exactly when it exists, so a sweep that is rerun skips it; a finished run that
recorded other settings than the rerun asks for is refused instead of being taken for one).
Seeds fix the agent's initialisation, exploration and the environment's noise: a run is
reproducible on one thread.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from experiments.rl.agents import DQNSettings, SACSettings, make_dqn, make_sac
from experiments.rl.oracle_monitor import EpisodeRecord, OracleReturnMonitor
from experiments.rl.swapped_source import SWAPS, Swap, SwappedSource
from spectator.client.wire import Observe, check_observe
from spectator.tasks.registry import get_task, make_env, make_oracle
from spectator.training.runs import write_json

__all__ = [
    "DEFAULT_EPISODES",
    "FINAL_EPISODES",
    "HIDDEN_CHOICES",
    "LEARNT_REWARDS",
    "REWARD_SOURCES",
    "FinishedRunConflictError",
    "FirstMemberHidden",
    "RLRunSpec",
    "RunFinishedError",
    "default_checkpoint",
    "final_return",
    "finished_run_conflicts",
    "is_finished",
    "make_reward_env",
    "read_episodes",
    "run_dir",
    "run_experiment",
    "source_name",
    "standardised_env",
]

log = logging.getLogger(__name__)

Via = Literal["local", "http"]
#: What an ensemble's reward source appends: every member's h (``all``, the service's layout)
#: or member 0's alone (``first``).
Hidden = Literal["all", "first"]
HIDDEN_CHOICES: tuple[str, ...] = ("all", "first")
LEARNT_REWARDS: tuple[str, ...] = ("csc", "ins", "emb", "isnn")
REWARD_SOURCES: tuple[str, ...] = ("oracle", "oracle-no-hidden", *LEARNT_REWARDS)
#: Early et al. 2022, appendix F: 400 episodes on the 2D tasks, 800 on Lunar Lander.
DEFAULT_EPISODES: dict[str, int] = {"nav2d": 400, "lunar": 800}
#: The paper's RL figure: each run's mean oracle return over its last 50 episodes.
FINAL_EPISODES = 50
EPISODE_FIELDS = (
    "episode",
    "length",
    "env_steps",
    "oracle_return",
    "agent_return",
    "seconds",
    "end_state",
    "end_hidden",
)
# Vector fields of a row: space-separated numbers (empty in files written before they were).
_VECTOR_FIELDS = ("end_state", "end_hidden")


def _csv_value(episode: EpisodeRecord, field: str) -> Any:
    value = getattr(episode, field)
    return " ".join(f"{v:.6g}" for v in value) if field in _VECTOR_FIELDS else value


def _vector(text: str | None) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or "").split())


class RunFinishedError(Exception):
    """The run is already finished (its ``summary.json`` exists); nothing was run.

    ``summary`` is that file's content, as read to compare its settings with the spec's.
    """

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.summary = summary


class FinishedRunConflictError(ValueError):
    """A finished run in the spec's directory was trained with other settings than the spec
    asks for; nothing was run (skipping it would pass its result off as this spec's)."""


@dataclass(frozen=True)
class RLRunSpec:
    """What one run trains on.

    Attributes:
        task: a task with an environment (``timer``, ``moving``, ``key``, ``charger``,
            ``lunar_lander``).
        reward: one of :data:`REWARD_SOURCES`.
        seed: seeds the agent, its exploration and the environment.
        out: the root of run directories (``runs/rl``).
        episodes: training episodes (by default, those of Early et al. 2022, appendix F).
        via: where a learnt reward runs: ``local`` (in-process) or ``http`` (the service).
        url: the service's base URL for ``via="http"`` (``None``: the client's default).
        model: the served model name for ``via="http"`` (default ``<task>-<reward>``).
        observe: what a learnt reward appends: ``"h"`` (as the paper), ``"hc"`` (h and the
            LSTM cell state c) or ``"htc"`` (h and tanh(c)); ignored by the oracle sources.
        checkpoint: the checkpoint for ``via="local"`` (default: the shipped one).
        hidden: for an ensemble checkpoint (``via="local"``), ``"all"`` appends every
            member's h side by side (K·H numbers, as served) and ``"first"`` member 0's h
            alone (H numbers); the reward is the members' mean either way.
        swap: an ablation (``experiments.rl.ablation``): ``"oracle-state"`` or
            ``"oracle-reward"`` replaces that half of the learnt source by the oracle's
            (``via="local"`` only); ``None`` runs the source as it is.
        dqn: DQN settings (2D tasks).
        sac: SAC settings (Lunar Lander).
    """

    task: str
    reward: str
    seed: int
    out: Path
    episodes: int | None = None
    via: Via = "local"
    url: str | None = None
    model: str | None = None
    observe: Observe = "h"
    checkpoint: Path | None = None
    swap: Swap | None = None
    hidden: Hidden = "all"
    dqn: DQNSettings = field(default_factory=DQNSettings)
    sac: SACSettings = field(default_factory=SACSettings)

    def __post_init__(self) -> None:
        spec = get_task(self.task)
        if not spec.has_env:
            raise ValueError(
                f"the {self.task} task is a toy bag dataset with no environment to train an "
                "agent in: choose timer, moving, key, charger or lunar_lander"
            )
        if self.reward not in REWARD_SOURCES:
            raise ValueError(
                f"unknown reward {self.reward!r}: choose one of {', '.join(REWARD_SOURCES)}"
            )
        if self.via not in ("local", "http"):
            raise ValueError(f"via must be 'local' or 'http', got {self.via!r}")
        check_observe(self.observe)
        if self.swap is not None:
            if self.swap not in SWAPS:
                raise ValueError(f"unknown swap {self.swap!r}: choose one of {', '.join(SWAPS)}")
            if not self.learnt or self.via != "local":
                raise ValueError("a swap ablates a learnt reward run in-process (via='local')")
        if self.hidden not in HIDDEN_CHOICES:
            raise ValueError(f"hidden must be 'all' or 'first', got {self.hidden!r}")
        if self.hidden == "first" and (not self.learnt or self.via != "local"):
            raise ValueError("hidden='first' picks one member of a learnt ensemble in-process")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes}")

    @property
    def learnt(self) -> bool:
        return self.reward in LEARNT_REWARDS

    @property
    def n_episodes(self) -> int:
        return self.episodes or DEFAULT_EPISODES[get_task(self.task).preset]

    @property
    def agent_settings(self) -> DQNSettings | SACSettings:
        """The settings of the agent this task trains: SAC on Lunar Lander, else DQN."""
        return self.sac if get_task(self.task).preset == "lunar" else self.dqn

    @property
    def model_name(self) -> str:
        return self.model or f"{self.task}-{self.reward}"

    @property
    def directory(self) -> Path:
        source = source_name(self.reward, self.via, self.observe, self.swap, self.hidden)
        return run_dir(self.out, self.task, source, self.seed)


def source_name(
    reward: str, via: str, observe: str = "h", swap: str | None = None, hidden: str = "all"
) -> str:
    """The run-directory name of a reward source: ``oracle``, ``csc-http``, ``ins-local``,
    ``csc-hc-http`` (h and c appended), ``csc-htc-http`` (h and tanh(c)), an ablation
    ``csc-htc-local-oracle-reward``, an ensemble's member 0's h alone ``csc-local-first``…"""
    if reward not in LEARNT_REWARDS:
        return reward
    name = f"{reward}-{via}" if observe == "h" else f"{reward}-{observe}-{via}"
    if hidden != "all":
        name = f"{name}-{hidden}"
    return name if swap is None else f"{name}-{swap}"


class FirstMemberHidden(gym.ObservationWrapper[Any, Any, Any]):
    """Keeps the state and member 0's appended h of an ensemble's ``[s ; h_0 … h_K−1]``."""

    def __init__(self, env: gym.Env[Any, Any], obs_dim: int, member_hidden: int) -> None:
        super().__init__(env)
        self.keep = obs_dim + member_hidden
        space = env.observation_space
        assert isinstance(space, gym.spaces.Box)
        self.observation_space = gym.spaces.Box(
            space.low[: self.keep], space.high[: self.keep], dtype=space.dtype
        )

    def observation(self, observation: Any) -> Any:
        return observation[: self.keep]


def run_dir(out: Path, task: str, source: str, seed: int) -> Path:
    return out / task / source / f"s{seed:02d}"


def is_finished(directory: Path) -> bool:
    return (directory / "summary.json").is_file()


def finished_run_conflicts(spec: RLRunSpec, summary: dict[str, Any]) -> list[str]:
    """How the finished run whose ``summary`` is given differs from what ``spec`` would
    train, one ``"name: recorded there, asked here"`` line per difference (none: it is this
    spec's run).

    Compared: the agent's settings (a setting that a run's summary predates counts as its
    default then), the episode count, and, when ``spec`` names a checkpoint, the checkpoint.
    The shipped default checkpoint and a served model's version are not compared: a finished
    run records its model's name, version and content hash for the results page to show.
    """
    conflicts = []
    recorded = summary.get("settings")
    if isinstance(recorded, dict):
        settings = spec.agent_settings
        defaults = type(settings)().as_dict()
        for name, asked in settings.as_dict().items():
            had = recorded.get(name, defaults[name])
            if had != asked:
                conflicts.append(f"{name}: {had!r} there, {asked!r} here")
    episodes = summary.get("episodes")
    if episodes is not None and episodes != spec.n_episodes:
        conflicts.append(f"episodes: {episodes} there, {spec.n_episodes} here")
    checkpoint = summary.get("checkpoint")
    if (
        spec.checkpoint is not None
        and checkpoint is not None
        and Path(checkpoint).resolve() != spec.checkpoint.resolve()
    ):
        conflicts.append(f"checkpoint: {checkpoint} there, {spec.checkpoint} here")
    return conflicts


def default_checkpoint(task: str, arch: str) -> Path:
    """The highest shipped version ``models/checkpoints/<task>-<arch>/v<N>.safetensors``."""
    from spectator import models

    folder = Path(models.__file__).parent / "checkpoints" / f"{task}-{arch}"
    versions = sorted(
        folder.glob("v*.safetensors"), key=lambda p: int(p.stem[1:]) if p.stem[1:].isdigit() else -1
    )
    if not versions:
        raise FileNotFoundError(
            f"no shipped {task}-{arch} checkpoint under {folder}: pass --checkpoint "
            f"(e.g. runs/{task}/{arch}/r00/model.safetensors) or use --via http"
        )
    return versions[-1]


def make_reward_env(spec: RLRunSpec) -> gym.Env[Any, Any]:
    """The task's environment with the spec's reward source, observations ``[s ; h]``."""
    if spec.reward == "oracle":
        return make_env(spec.task, append_hidden=True)
    if spec.reward == "oracle-no-hidden":
        return make_env(spec.task, append_hidden=False)
    # An ablation needs the oracle's reward and hidden state alongside (in ``info``).
    env = make_env(spec.task, oracle_reward=spec.swap is not None)
    if spec.via == "local":
        from spectator.training.local_reward import LocalReward

        checkpoint = spec.checkpoint or default_checkpoint(spec.task, spec.reward)
        learnt: gym.Env[Any, Any] = LocalReward(env, checkpoint, observe=spec.observe)
        if spec.hidden == "first":
            from spectator.models import EnsembleRewardModel

            model = learnt.checkpoint.model  # type: ignore[attr-defined]
            if not isinstance(model, EnsembleRewardModel) or spec.observe != "h":
                raise ValueError(
                    f"hidden='first' needs an ensemble checkpoint and observe='h'; {checkpoint} "
                    f"is a {type(model).__name__}"
                )
            obs_dim = len(get_task(spec.task).obs_names)
            learnt = FirstMemberHidden(learnt, obs_dim, model.member_hidden_size)
        if spec.swap is None:
            return learnt
        oracle = make_oracle(spec.task)
        return SwappedSource(learnt, spec.swap, oracle, obs_dim=len(get_task(spec.task).obs_names))
    from spectator.client import RemoteReward

    return RemoteReward(env, spec.model_name, url=spec.url, observe=spec.observe)


def final_return(returns: Sequence[float], last: int = FINAL_EPISODES) -> float:
    """The mean of the last ``last`` returns (all of them if there are fewer)."""
    if not returns:
        raise ValueError("no episodes")
    return float(np.mean(returns[-last:]))


def read_episodes(directory: Path) -> list[EpisodeRecord]:
    """The episodes of a run directory (finished or not) from its ``episodes.csv``."""
    path = directory / "episodes.csv"
    with path.open(newline="") as f:
        return [
            EpisodeRecord(
                episode=int(row["episode"]),
                length=int(row["length"]),
                env_steps=int(row["env_steps"]),
                oracle_return=float(row["oracle_return"]),
                agent_return=float(row["agent_return"]),
                seconds=float(row["seconds"]),
                end_state=_vector(row.get("end_state")),
                end_hidden=_vector(row.get("end_hidden")),
            )
            for row in csv.DictReader(f)
        ]


def _describe_reward(spec: RLRunSpec, env: gym.Env[Any, Any]) -> dict[str, Any]:
    """What scored the run: the reward source and, for a learnt one, which model exactly."""
    if not spec.learnt:
        return {"reward": spec.reward}
    from spectator.client import RemoteReward
    from spectator.training.local_reward import LocalReward

    described: dict[str, Any] = {"reward": spec.reward, "via": spec.via, "observe": spec.observe}
    while isinstance(env, gym.Wrapper) and not isinstance(env, RemoteReward | LocalReward):
        env = env.env  # the learnt source under FirstMemberHidden
    if isinstance(env, RemoteReward):
        served = env.client.model(env.model_name, version=env.model_version)
        described.update(url=env.client.base_url, content_hash=served.details.get("content_hash"))
    if isinstance(env, LocalReward):
        described.update(
            checkpoint=str(env.checkpoint.path),
            content_hash=env.checkpoint.metadata.get("content_hash"),
        )
    if isinstance(env, RemoteReward | LocalReward):
        described.update(model=env.model_name, model_version=env.model_version)
    return described


def standardised_env(env: gym.Env[Any, Any]) -> Any:
    """``env`` as a one-env ``VecNormalize`` that standardises observations, not rewards."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    return VecNormalize(DummyVecEnv([lambda: env]), norm_obs=True, norm_reward=False)


def run_experiment(
    spec: RLRunSpec, on_episode: Callable[[EpisodeRecord], None] | None = None
) -> dict[str, Any]:
    """Trains one agent and returns (and writes) its summary.

    Raises :class:`RunFinishedError` if the run is finished, or
    :class:`FinishedRunConflictError` if a finished run there had other settings.

    ``on_episode`` is called with each finished episode (progress reports).
    """
    import stable_baselines3
    import torch
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

    directory = spec.directory
    if is_finished(directory):
        finished = json.loads((directory / "summary.json").read_text())
        conflicts = finished_run_conflicts(spec, finished)
        if conflicts:
            raise FinishedRunConflictError(
                f"{directory} is a finished run with other settings ({'; '.join(conflicts)})"
            )
        raise RunFinishedError(f"{directory} is finished (its summary.json exists)", finished)
    torch.set_num_threads(1)
    directory.mkdir(parents=True, exist_ok=True)
    task = get_task(spec.task)
    reward_env = make_reward_env(spec)
    reward_info = _describe_reward(spec, reward_env)

    with (directory / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
        writer.writeheader()

        def record(episode: EpisodeRecord) -> None:
            writer.writerow({k: _csv_value(episode, k) for k in EPISODE_FIELDS})
            f.flush()
            if on_episode is not None:
                on_episode(episode)

        env = OracleReturnMonitor(reward_env, make_oracle(spec.task), on_episode=record)
        started = time.perf_counter()
        try:
            agent_env = standardised_env(env) if spec.agent_settings.normalize_obs else env
            if task.preset == "lunar":
                agent: Any = make_sac(agent_env, spec.seed, spec.sac)
                settings = {"agent": "SAC", **spec.sac.as_dict()}
            else:
                agent = make_dqn(agent_env, spec.seed, spec.dqn)
                settings = {"agent": "DoubleDQN", **spec.dqn.as_dict()}
            agent.learn(
                total_timesteps=spec.n_episodes * task.max_steps,
                callback=StopTrainingOnMaxEpisodes(spec.n_episodes),
            )
        finally:
            env.close()
        wall = time.perf_counter() - started

    episodes = env.episodes
    steps = episodes[-1].env_steps if episodes else 0
    summary = {
        "task": spec.task,
        "source": source_name(spec.reward, spec.via, spec.observe, spec.swap, spec.hidden),
        "hidden": spec.hidden,
        "seed": spec.seed,
        "episodes": len(episodes),
        "env_steps": steps,
        "wall_s": round(wall, 2),
        "env_steps_per_s": round(steps / wall, 1) if wall > 0 else None,
        "final_oracle_return": final_return([e.oracle_return for e in episodes]),
        "final_agent_return": final_return([e.agent_return for e in episodes]),
        "final_episodes": FINAL_EPISODES,
        "settings": settings,
        "torch_threads": torch.get_num_threads(),
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
        },
        **reward_info,
    }
    write_json(directory / "summary.json", summary)
    log.info("finished %s: final oracle return %.2f", directory, summary["final_oracle_return"])
    return summary
