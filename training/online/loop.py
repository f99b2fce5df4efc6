"""The online loop: an agent trains on a served reward model while its episodes are labelled
and the model is retrained under it: :class:`OnlineLoop` and :func:`run_loop`.

One process runs the agent (SB3 ``learn``, one call for the whole run) and, between its
environment steps (an SB3 callback, :meth:`OnlineLoop.tick`), everything else:

- the agent's finished episodes go to the label store (``POST /v1/episodes``, ids
  ``loop-<id>-s<start>-<n>``) and to ``episodes.jsonl`` (version, returns);
- every ``label_every`` environment steps, a labelling round
  (:class:`~spectator.training.online.labelling.LabelRounds`);
- every ``retrain_every`` new labels, a gated retrain in a child process
  (:class:`~spectator.training.online.retrain_job.RetrainJob`), polled each step; a version
  it publishes is loaded by the server (``POST /v1/admin/reload``) and adopted by the
  agent's environment (:class:`~spectator.training.online.versioned_reward.LoopVecReward`:
  new episodes on it, running ones finish on theirs), and an off-policy agent's replay
  buffer is relabelled with it (:class:`~spectator.training.online.replay.EpisodeReplayBuffer`);
- every ``checkpoint_every`` steps, the agent, its replay buffer and the state are saved.

docs/guide/loop.md describes the whole, the status file and resuming.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv

from spectator.client import NotFound, RewardClient
from spectator.training.online.agents import (
    agent_class,
    hold_learning,
    make_agent,
    release_learning,
)
from spectator.training.online.config import RESUMABLE_CHANGES, LoopConfig, LoopConfigError
from spectator.training.online.labellers import (
    HTTPCallbackLabeller,
    Labeller,
    OracleLabeller,
    PeopleLabeller,
    builtin_return_fn,
    parse_noise,
)
from spectator.training.online.labelling import LabelRounds
from spectator.training.online.own_server import OwnServer
from spectator.training.online.replay import EpisodeReplayBuffer
from spectator.training.online.retrain_job import RetrainJob
from spectator.training.online.state import LoopState, StatusLog
from spectator.training.online.versioned_reward import Episode, LoopVecReward

__all__ = ["LoopSummary", "OnlineLoop", "run_loop"]

log = logging.getLogger(__name__)

EnvFactory = Callable[[], gym.Env[Any, Any]]


@dataclass(frozen=True)
class LoopSummary:
    """What a finished run did."""

    directory: Path
    env_steps: int
    episodes: int
    labels: int
    versions: list[int]
    final_return: float | None


def _import_function(text: str) -> Callable[..., Any]:
    import importlib

    module, _, name = text.partition(":")
    if not module or not name:
        raise LoopConfigError(f"--return-fn {text!r}: give module:function")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise LoopConfigError(f"--return-fn {text!r}: {exc}") from None
    if not callable(fn):
        raise LoopConfigError(f"--return-fn {text!r} is not a function")
    return fn  # type: ignore[no-any-return]


def default_labeller(config: LoopConfig) -> Labeller:
    """The labeller ``config`` names (oracle, callback or people).

    Raises:
        LoopConfigError: an oracle for a user task without ``return_fn``.
    """
    if config.labeller == "callback":
        assert config.callback_url is not None
        return HTTPCallbackLabeller(config.callback_url, token=config.token)
    if config.labeller == "people":
        return PeopleLabeller()
    from spectator.tasks.registry import TASKS

    if config.return_fn:
        fn = _import_function(config.return_fn)
    elif config.task in TASKS:
        fn = builtin_return_fn(config.task)
    else:
        raise LoopConfigError(
            f"--labeller oracle on the user task {config.task}: give its true return with "
            "--return-fn module:function (observations (T, D) -> float)"
        )
    return OracleLabeller(fn, config.kind, parse_noise(config.kind, config.noise), seed=config.seed)


def default_env_factory(config: LoopConfig) -> EnvFactory:
    """The task's environment: a built-in task's (``make_env``, its oracle's reward kept as
    the environment's, so the agent's true return is logged) or ``gymnasium.make(env_id)``.

    Raises:
        LoopConfigError: a user task without ``env_id``.
    """
    from spectator.tasks.registry import TASKS

    if config.env_id is None and config.task not in TASKS:
        raise LoopConfigError(
            f"--task {config.task} is not built-in (key, charger, timer, moving, "
            "lunar_lander): give its environment with --env GYM_ID"
        )
    if config.env_id is not None:
        env_id = config.env_id
        return lambda: gym.make(env_id)
    from spectator.tasks import make_env

    task = config.task
    return lambda: make_env(task)


class _Tick(BaseCallback):
    def __init__(self, loop: OnlineLoop) -> None:
        super().__init__()
        self.loop = loop

    def _on_step(self) -> bool:
        self.loop.tick()
        return True


class OnlineLoop:
    """One loop (module docstring); :meth:`run` runs it to ``config.env_steps`` or resumes it.

    Args:
        config: the settings (checked first: :class:`LoopConfigError`).
        labeller: who labels (default: the one ``config`` names).
        env_fn: makes one sub-environment (default: the task's).
        agent_cls: the SB3 class (default: ``config.algo``'s); ``agent_kwargs`` override
            :func:`~spectator.training.online.agents.make_agent`'s settings.
        echo: where progress lines go (``None``: nowhere).
    """

    def __init__(
        self,
        config: LoopConfig,
        *,
        labeller: Labeller | None = None,
        env_fn: EnvFactory | None = None,
        agent_cls: type[BaseAlgorithm] | None = None,
        agent_kwargs: dict[str, Any] | None = None,
        echo: Callable[[str], None] | None = print,
    ) -> None:
        config.check()
        self.config = config
        self.dir = config.directory
        self.labeller = labeller or default_labeller(config)
        self.env_fn = env_fn or default_env_factory(config)
        self.agent_cls = agent_cls or agent_class(config.algo)
        self.agent_kwargs = dict(config.agent_options, **(agent_kwargs or {}))
        self.echo = echo or (lambda _: None)
        self.state_path = self.dir / "state.json"
        self.status = StatusLog(self.dir / "status.jsonl")
        self.server: OwnServer | None = None
        self.job: RetrainJob | None = None
        self.returns: deque[float] = deque(maxlen=20)
        self.episodes_done = 0
        self._stale_check = False
        self._saved_at = -1

    # -- set-up ----------------------------------------------------------------------------------
    def _load_state(self) -> tuple[LoopState, bool]:
        record = self.config.as_record()
        if not self.state_path.exists():
            loop_id = self.config.loop_id or secrets.token_hex(4)
            return LoopState(config=record, loop_id=loop_id), False
        state = LoopState.load(self.state_path)
        changed = [
            k
            for k in sorted(set(record) | set(state.config))
            if k not in RESUMABLE_CHANGES and record.get(k) != state.config.get(k)
        ]
        if changed:
            shown = ", ".join(f"{k}: {state.config.get(k)!r} → {record.get(k)!r}" for k in changed)
            raise LoopConfigError(
                f"{self.dir} holds a loop started with other settings ({shown}): resume it "
                "with the same options, or start a new loop in another --dir"
            )
        state.config = record
        return state, True

    def save_state(self) -> None:
        self.state.save(self.state_path)

    def _connect(self) -> RewardClient:
        config = self.config
        if config.server is None:
            self.server = OwnServer(
                config.resolved_models_dir(),
                config.resolved_label_store(),
                self.dir / "server.log",
                loop=self.dir,
            )
            self.server.wait_ready()
            url = self.server.url
            self.echo(f"the loop's server: {url}; watch it at {url}/ui#/loops")
        else:
            url = config.server
        client = RewardClient(url, token=config.token)
        if not client.ready():
            raise LoopConfigError(f"the server at {url} is not ready (GET /readyz)")
        return client

    def _ensure_task(self, obs_dim: int) -> None:
        from spectator.tasks.registry import TASKS

        if self.config.task in TASKS:
            return
        try:
            spec = self.client.task(self.config.task)
        except NotFound:
            self.client.create_task(self.config.task, obs_dim)
            return
        if int(spec["obs_dim"]) != obs_dim:
            raise LoopConfigError(
                f"task {self.config.task!r} observes {spec['obs_dim']} features; its "
                f"environment observes {obs_dim}"
            )

    def _latest_version(self) -> int | None:
        try:
            return self.client.model(self.config.model).version
        except NotFound:
            return None

    # -- run -------------------------------------------------------------------------------------
    def run(self) -> LoopSummary:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.state, resumed = self._load_state()
        self.state.starts += 1
        self.save_state()
        self.client = self._connect()
        try:
            return self._run(resumed)
        finally:
            if self.job is not None:
                self.job.stop()
            self.client.close()
            if self.server is not None:
                self.server.stop()

    def _run(self, resumed: bool) -> LoopSummary:
        config = self.config
        venv = DummyVecEnv([self.env_fn] * config.n_envs)
        obs_dim = int(np.prod(venv.observation_space.shape or (0,)))
        self._ensure_task(obs_dim)
        hidden = 0 if config.arch == "isnn" else 2
        prefix = f"loop-{self.state.loop_id}-s{self.state.starts}"
        self.env = LoopVecReward(venv, config.model, self.client, hidden, prefix)
        self.rounds = LabelRounds(
            client=self.client,
            labeller=self.labeller,
            state=self.state,
            save=self.save_state,
            task=config.task,
            kind=config.kind,
            label_store=config.resolved_label_store(),
            budget=config.budget,
            per_round=config.labels_per_round,
            strategy=config.strategy,
            query_model=config.query_model,
            seed=config.seed,
        )
        if self.labeller.passive and self.state.people_base is None:
            self.state.people_base = self.rounds.stored_labels()
            self.save_state()
        agent_path, buffer_path = self._checkpoint_paths(self.state.env_steps)
        if resumed and agent_path.exists():
            self.agent = self.agent_cls.load(agent_path, env=self.env, device="cpu")
            if isinstance(self.agent, OffPolicyAlgorithm) and buffer_path.exists():
                self.agent.load_replay_buffer(buffer_path)
            buffer = getattr(self.agent, "replay_buffer", None)
            self._event(
                "resume",
                labels=self.rounds.used(),
                agent_steps=self.steps,
                buffer_transitions=None if buffer is None else int(buffer.size() * buffer.n_envs),
            )
        else:
            self.agent = make_agent(
                config.algo, self.env, raw_dim=obs_dim, env_steps=config.env_steps,
                seed=config.seed, cls=self.agent_cls, **self.agent_kwargs,
            )  # fmt: skip
            hold_learning(self.agent)
            self._event("start", config=config.as_record())
        latest = self._latest_version()
        if latest is not None:
            self._adopt(latest, report=None)
        self.next_round = self.agent.num_timesteps
        self.next_checkpoint = self.agent.num_timesteps + config.checkpoint_every
        remaining = config.env_steps - self.agent.num_timesteps
        if remaining > 0:
            self.agent.learn(
                remaining, callback=_Tick(self), reset_num_timesteps=not resumed,
                progress_bar=False,
            )  # fmt: skip
        self._finish()
        return LoopSummary(
            directory=self.dir,
            env_steps=int(self.agent.num_timesteps),
            episodes=self.episodes_done,
            labels=self.rounds.used(),
            versions=[v["version"] for v in self.state.versions],
            final_return=float(np.mean(self.returns)) if self.returns else None,
        )

    @property
    def steps(self) -> int:
        return int(self.agent.num_timesteps)

    def _event(self, event: str, **fields: Any) -> None:
        self.status.write(event, self.steps if hasattr(self, "agent") else 0, **fields)

    # -- each step -------------------------------------------------------------------------------
    def tick(self) -> None:
        finished = self.env.take_finished()
        if finished:
            self._store_episodes(finished)
        # An episode's last transition is stored after this callback: look one step later.
        check, self._stale_check = self._stale_check, bool(finished)
        buffer = getattr(self.agent, "replay_buffer", None)
        if check and self.config.relabel and isinstance(buffer, EpisodeReplayBuffer):
            stale = buffer.stale_finished()
            if stale and buffer.version is not None:
                buffer.relabel(
                    self.client, self.config.model, buffer.version,
                    self.env.h0_of(buffer.version), stale,
                )  # fmt: skip
        if self.job is not None:
            report = self.job.poll()
            if report is not None:
                self._retrain_done(report)
        if self.steps >= self.next_round:
            self.next_round = self.steps + self.config.label_every
            self._round()
        if self.steps >= self.next_checkpoint:
            self.next_checkpoint = self.steps + self.config.checkpoint_every
            self.checkpoint()

    def _store_episodes(self, episodes: list[Episode]) -> None:
        items = [{"observations": e.observations, "episode_id": e.episode_id} for e in episodes]
        answers = self.client.add_episodes(self.config.task, items, source="loop")
        lines = []
        for episode, answer in zip(episodes, answers, strict=True):
            stored = "episode_id" in answer
            if not stored:
                log.warning("episode %s not stored: %s", episode.episode_id, answer.get("detail"))
            self.returns.append(episode.env_return)
            self.episodes_done += 1
            lines.append(
                json.dumps(
                    {
                        "episode_id": episode.episode_id,
                        "version": episode.version,
                        "steps": len(episode.states),
                        "served_return": round(episode.served_return, 6),
                        "env_return": round(episode.env_return, 6),
                        "env_steps": self.steps,
                        "stored": stored,
                    }
                )
            )
        self.state.episodes_stored += len(episodes)
        with (self.dir / "episodes.jsonl").open("a", encoding="utf-8") as out:
            out.write("\n".join(lines) + "\n")

    def _round(self) -> None:
        result = self.rounds.run()
        used = self.rounds.used()
        self._check_new_version()
        self._event(
            "labels",
            labels=used,
            budget=self.config.budget,
            asked=result.asked,
            answered=result.answered,
            declined=result.declined,
            sent=result.sent,
            unavailable=result.unavailable,
            version=self.env.adopted,
            episodes=self.episodes_done,
            mean_env_return=float(np.mean(self.returns)) if self.returns else None,
        )
        self.echo(
            f"steps {self.steps:,}/{self.config.env_steps:,}  "
            f"episodes {self.state.episodes_stored}  "
            f"labels {used}/{self.config.budget}  version {self.env.adopted or '-'}  "
            f"return (last {len(self.returns)}) "
            + (f"{np.mean(self.returns):.2f}" if self.returns else "-")
            + (f"  labeller unavailable: {result.unavailable}" if result.unavailable else "")
        )
        self._maybe_retrain(used)

    def _send_pending_labels(self) -> None:
        """Stores what the labeller answered but the store has not acknowledged yet."""
        if not self.labeller.passive and self.state.answered:
            self.rounds.send_answered()

    def _maybe_retrain(self, used: int, *, final: bool = False) -> None:
        if self.job is not None:
            return
        state = self.state
        due = used - state.labels_at_retrain >= self.config.retrain_every
        retry = state.waiting_at is not None and used > state.waiting_at
        if final:  # the labels paid for since the last retrain become a model too
            due = used > state.labels_at_retrain and state.waiting_at != used
        if not (due or retry):
            return
        config = self.config
        current = self.env.adopted
        overrides = {
            "max_epochs": config.retrain_epochs,
            "batch_size": config.retrain_batch_size,
            "seed": config.seed + state.retrains,
        }
        spec = {
            "model": config.model,
            "labels": config.resolved_label_store(),
            "models_dir": str(config.resolved_models_dir()),
            "kind": config.kind,
            "from_scratch": not (config.fine_tune and current is not None),
            "train_overrides": overrides,
            "tolerance": config.tolerance,
        }
        jobs = self.dir / "retrain"
        jobs.mkdir(exist_ok=True)
        self.job = RetrainJob(
            jobs / "spec.json", jobs / "report.json", jobs / "retrain.log", labels=used
        )
        self.job.start(spec)
        state.labels_at_retrain = used
        state.retrains += 1
        self.save_state()
        self._event("retrain-started", labels=used, current_version=current)
        self.echo(f"retraining {config.model} on {used} labels (current: v{current or '-'})")
        if config.sync_retrain:
            self._retrain_done(self.job.wait())

    def _retrain_done(self, report: dict[str, Any]) -> None:
        assert self.job is not None
        labels, self.job = self.job.labels, None
        status = report["status"]
        self.state.waiting_at = labels if status == "waiting" else None
        fields = {k: report.get(k) for k in ("status", "version", "gate", "message", "seconds")}
        self._event("retrain", labels=labels, **fields)
        if status == "published":
            self._reload()
            self._adopt(int(report["version"]), report)
        else:
            self.echo(f"retrain on {labels} labels: {status} {report.get('message') or ''}")
        self.save_state()

    def _reload(self) -> None:
        try:
            self.client.request("POST", "/v1/admin/reload")
        except Exception as exc:  # the server also finds it at its next poll
            log.warning("reload failed: %s", exc)

    def _check_new_version(self) -> None:
        latest = self._latest_version()
        if latest is not None and latest != self.env.adopted and self.job is None:
            self._adopt(latest, report=None)

    def _adopt(self, version: int, report: dict[str, Any] | None) -> None:
        if version == self.env.adopted:
            return
        self.env.adopt(version)
        release_learning(self.agent, self.config.learning_starts)
        known = {v["version"] for v in self.state.versions}
        if version not in known:
            gate = report.get("gate") if report else self._gate_of(version)
            record = {
                "version": version,
                "labels": self.rounds.used(),
                "at_env_steps": self.steps,
                "gate": gate,
                "seconds": None if report is None else report.get("seconds"),
            }
            self.state.versions.append(record)
            self.save_state()
            self._event("version", **record)
        relabelled = None
        buffer = getattr(self.agent, "replay_buffer", None)
        if isinstance(buffer, EpisodeReplayBuffer) and buffer.size() and buffer.version != version:
            # Without relabelling the buffer is only measured: how stale it now is.
            start = time.monotonic()
            done = buffer.relabel(
                self.client, self.config.model, version, self.env.h0_of(version),
                measure_only=not self.config.relabel,
            )  # fmt: skip
            relabelled = done.transitions if self.config.relabel else None
            self._event(
                "relabel" if self.config.relabel else "stale-buffer",
                version=version, episodes=done.episodes, transitions=done.transitions,
                requests=done.requests, seconds=round(time.monotonic() - start, 3),
                reward_change=done.reward_change, hidden_change=done.hidden_change,
            )  # fmt: skip
        self.echo(
            f"{self.config.model} v{version} adopted: new episodes start on it"
            + ("" if relabelled is None else f"; {relabelled:,} stored transitions relabelled")
        )

    def _gate_of(self, version: int) -> dict[str, Any] | None:
        from spectator.models import read_checkpoint

        folder = self.config.resolved_models_dir()
        for path in sorted(folder.rglob("*.safetensors")) if folder.is_dir() else []:
            try:
                meta = read_checkpoint(path, verify=False).metadata
            except Exception:
                continue
            if f"{meta.get('task')}-{meta.get('model', {}).get('arch')}" == self.config.model and (
                meta.get("version") == version
            ):
                gate = meta.get("gate")
                return gate if isinstance(gate, dict) else None
        return None

    # -- saving ----------------------------------------------------------------------------------
    def _checkpoint_paths(self, steps: int) -> tuple[Path, Path]:
        folder = self.dir / "checkpoints"
        return folder / f"agent-{steps}.zip", folder / f"replay-{steps}.pkl"

    def checkpoint(self) -> None:
        """Saves the agent and its replay buffer under the step count, then the state that
        names them (atomically), then removes older saves: a crash at any point leaves the
        state naming a complete, matching pair."""
        agent_path, buffer_path = self._checkpoint_paths(self.steps)
        agent_path.parent.mkdir(exist_ok=True)
        if isinstance(self.agent, OffPolicyAlgorithm):
            tmp = buffer_path.with_name(f".{buffer_path.name}")
            self.agent.save_replay_buffer(tmp)
            os.replace(tmp, buffer_path)
        tmp = agent_path.with_name(f".{agent_path.name}")
        self.agent.save(tmp)
        os.replace(tmp, agent_path)
        self.state.env_steps = self.steps
        self.save_state()
        for old in agent_path.parent.iterdir():
            if old not in (agent_path, buffer_path):
                old.unlink(missing_ok=True)
        self._saved_at = self.steps
        self._event("checkpoint", labels=self.rounds.used())

    def _finish(self) -> None:
        finished = self.env.take_finished()
        if finished:
            self._store_episodes(finished)
        if self.job is not None:
            self.echo("waiting for the running retrain to finish")
            self._retrain_done(self.job.wait())
            self._saved_at = -1
        if self.config.final_retrain:
            self._send_pending_labels()
            self._maybe_retrain(self.rounds.used(), final=True)
            if self.job is not None:
                self._retrain_done(self.job.wait())
                self._saved_at = -1
        if self._saved_at != self.steps:
            self.checkpoint()
        self._event(
            "done",
            labels=self.rounds.used(),
            versions=[v["version"] for v in self.state.versions],
            episodes=self.episodes_done,
            mean_env_return=float(np.mean(self.returns)) if self.returns else None,
        )
        self.env.close()


def run_loop(config: LoopConfig, **options: Any) -> LoopSummary:
    """Runs (or resumes) the loop ``config`` describes; ``options`` go to :class:`OnlineLoop`."""
    return OnlineLoop(config, **options).run()
