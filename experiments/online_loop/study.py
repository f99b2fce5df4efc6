"""The online-loop study: oracle return against labels used and against environment steps.

Run as ``python -m experiments.online_loop run [--tasks ...] [--kinds ...] [--seeds N]`` (or
``experiments/scripts/online_loop.sh``), then ``python -m experiments.online_loop report``.

One run is one loop (:func:`spectator.training.online.run_loop`) on a built-in task (Key,
Charger, Timer), one label form (returns, or preferences), one seed: the paper's agent
(:class:`~experiments.rl.agents.DoubleDQN` with :class:`~experiments.rl.agents.DQNSettings`,
Early et al. 2022, appendix F, but 800 episodes of 100 steps where the paper's agents had 400,
ε over the first 400) on the served CSC model, an oracle labeller (noiseless by default,
``--noise`` otherwise), 25 labels every 10 episodes up to 1,000, a retrain every 100 new labels
(afresh, the task's recipe, published unless its test error is 5 % above the current version's),
``sync_retrain`` so that a run does not depend on how fast the machine trains, and episode ids
fixed by task, form and seed (``loop_id``), so that the two arms of
:mod:`experiments.online_loop.relabel_effect` label the same episodes until they diverge. The loop's
working folder (agent, replay buffer, label store, models) is
``data/online_loop/<task>/<kind>/s<seed>/`` (git-ignored); what git keeps is
``runs/online_loop/<task>/<kind>/s<seed>/``: ``summary.json`` (written last: a run with one
is finished and skipped when the study is run again), ``curve.csv`` (per 10 episodes: the
steps, the labels used, the version served, the mean oracle return) and ``versions.json``
(each published version's labels, steps and gate), ``retrains.json`` (every retrain, refused ones
included, with the gate's figures) and ``by_version.csv`` (per version served: its episodes'
share the oracle paid for, mean served and oracle returns, their correlation). The baselines
are read from the RL sweep's runs (``runs/rl/<task>/oracle/`` the oracle agent with its hidden
state, ``runs/rl/<task>/csc-http/`` the offline pipeline's CSC model from 5,000 random bags).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import time
from pathlib import Path
from typing import Any

__all__ = ["RUN_SETTINGS", "main", "retrains", "run_one", "summary_path", "write_by_version"]

TASKS = ("key", "charger", "timer")
KINDS = ("return", "preference")
#: The loop's settings in the study (docs/guide/loop.md explains each).
RUN_SETTINGS: dict[str, Any] = {
    "env_steps": 80_000,
    "budget": 1000,
    "labels_per_round": 25,
    "label_every": 1000,
    "retrain_every": 100,
    "checkpoint_every": 5000,
    "learning_starts": 128,
    "sync_retrain": True,
    "tolerance": 0.05,
}
BIN_EPISODES = 10
#: What the first attempt's runs (``report --earlier``) were: the settings before the study's.
EARLIER_ABOUT = (
    "**The first attempt** (`runs/online_loop-40k-tol0/`): the same loop with the paper's "
    "40,000 steps (400 episodes, so at most 400 return labels) and a gate without slack "
    "(`tolerance` 0), one seed. Its figures are why the study's settings are what they are:"
)


def run_path(out: Path, task: str, kind: str, seed: int) -> Path:
    return out / task / kind / f"s{seed:02d}"


def summary_path(out: Path, task: str, kind: str, seed: int) -> Path:
    return run_path(out, task, kind, seed) / "summary.json"


def _agent() -> tuple[type[Any], dict[str, Any]]:
    import torch as th

    from experiments.rl.agents import DoubleDQN, DQNSettings

    s = DQNSettings()
    kwargs = {
        "learning_rate": s.learning_rate,
        "buffer_size": s.buffer_size,
        "batch_size": s.batch_size,
        "tau": s.tau,
        "gamma": s.gamma,
        "train_freq": s.train_freq,
        "gradient_steps": s.gradient_steps,
        "target_update_interval": s.target_update_interval,
        "exploration_fraction": s.exploration_fraction,
        "exploration_initial_eps": s.exploration_initial_eps,
        "exploration_final_eps": s.exploration_final_eps,
        "replay_buffer_kwargs": {"handle_timeout_termination": not s.timeout_is_terminal},
        "policy_kwargs": {"net_arch": list(s.net_arch), "activation_fn": th.nn.ReLU},
        "device": "cpu",
    }
    return DoubleDQN, kwargs


def _curve(episodes: list[dict[str, Any]], status: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per BIN_EPISODES episodes: steps at the end, labels used by then, version, mean return."""
    label_marks = [(r["env_steps"], r["labels"]) for r in status if r["event"] == "labels"]
    rows = []
    for at in range(0, len(episodes), BIN_EPISODES):
        chunk = episodes[at : at + BIN_EPISODES]
        steps = int(chunk[-1]["env_steps"])
        labels = max((n for s, n in label_marks if s <= steps), default=0)
        rows.append(
            {
                "episodes": at + len(chunk),
                "env_steps": steps,
                "labels": labels,
                "version": chunk[-1]["version"],
                "oracle_return": round(sum(e["env_return"] for e in chunk) / len(chunk), 4),
            }
        )
    return rows


def retrains(status: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every retrain's outcome from a loop's status records: labels, step, published or
    refused (or waiting, failed), the gate's figures, seconds."""
    keep = ("labels", "env_steps", "status", "version", "gate", "message", "seconds")
    return [{k: r.get(k) for k in keep} for r in status if r["event"] == "retrain"]


def write_by_version(path: Path, episodes: list[dict[str, Any]]) -> None:
    """Per version served (none before the first): the episodes it scored, the share of them
    the oracle paid anything for, their mean served and oracle returns, and the Pearson
    correlation of the two over its episodes (blank where either is constant): whether the
    agent found the reward, or found where the model pays and the oracle does not."""
    import numpy as np

    groups: dict[Any, list[dict[str, Any]]] = {}
    for e in episodes:
        groups.setdefault(e["version"], []).append(e)
    rows = []
    for version, chunk in groups.items():
        served = np.array([e["served_return"] for e in chunk], dtype=float)
        true = np.array([e["env_return"] for e in chunk], dtype=float)
        constant = served.std() == 0 or true.std() == 0
        rows.append(
            {
                "version": "" if version is None else version,
                "episodes": len(chunk),
                "first_env_steps": int(chunk[0]["env_steps"]),
                "paid_share": round(float(np.mean(true > 0)), 4),
                "mean_served_return": round(float(served.mean()), 4),
                "mean_oracle_return": round(float(true.mean()), 4),
                "pearson": "" if constant else round(float(np.corrcoef(served, true)[0, 1]), 4),
            }
        )
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["version"])
        writer.writeheader()
        writer.writerows(rows)


def run_one(
    task: str,
    kind: str,
    seed: int,
    *,
    out: Path,
    work: Path,
    noise: str | None,
    quiet: bool,
    relabel: bool = True,
) -> dict[str, Any] | None:
    """One run (module docstring); ``None`` when it was finished already. ``relabel`` False
    leaves the replay buffer as it was collected when a version lands (its runs go to
    ``<kind>-no-relabel``; :mod:`experiments.online_loop.relabel_effect`)."""
    arm = kind if relabel else f"{kind}-no-relabel"
    from experiments.rl.experiment import FINAL_EPISODES
    from spectator.training.online import LoopConfig, StatusLog, run_loop
    from spectator.training.runs import write_json

    if summary_path(out, task, arm, seed).exists():
        return None
    directory = run_path(work, task, arm, seed)
    cls, kwargs = _agent()
    config = LoopConfig(
        task=task, directory=directory, kind=kind, noise=noise, seed=seed,  # type: ignore[arg-type]
        relabel=relabel, loop_id=f"{task}-{kind}-s{seed}", **RUN_SETTINGS,
    )  # fmt: skip
    start = time.monotonic()
    summary = run_loop(config, agent_cls=cls, agent_kwargs=kwargs, echo=None if quiet else print)
    episodes = [json.loads(line) for line in (directory / "episodes.jsonl").open()]
    status = StatusLog(directory / "status.jsonl").read()
    final = episodes[-FINAL_EPISODES:]
    versions = [r for r in status if r["event"] == "version"]
    result = {
        "task": task,
        "kind": kind,
        "relabel": relabel,
        "seed": seed,
        "noise": noise or "none",
        "settings": {**RUN_SETTINGS, "agent": cls.__name__, "arch": config.arch},
        "env_steps": summary.env_steps,
        "episodes": len(episodes),
        "labels": summary.labels,
        "versions": summary.versions,
        "final_episodes": len(final),
        "final_oracle_return": round(sum(e["env_return"] for e in final) / max(1, len(final)), 4),
        "first_version_at_steps": versions[0]["at_env_steps"] if versions else None,
        "wall_s": round(time.monotonic() - start, 1),
    }
    buffer = [r for r in status if r["event"] in ("relabel", "stale-buffer")]
    result["buffer_changes"] = [
        {k: r.get(k) for k in ("version", "transitions", "reward_change", "hidden_change")}
        for r in buffer
    ]
    folder = run_path(out, task, arm, seed)
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "curve.csv").open("w", newline="") as f:
        rows = _curve(episodes, status)
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["episodes"])
        writer.writeheader()
        writer.writerows(rows)
    keep = ("version", "labels", "at_env_steps", "gate", "seconds")
    write_json(folder / "versions.json", [{k: v.get(k) for k in keep} for v in versions])
    write_json(folder / "retrains.json", retrains(status))
    write_by_version(folder / "by_version.csv", episodes)
    write_json(folder / "summary.json", result)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.online_loop", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the study's loops (finished ones are skipped)")
    run.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    run.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    run.add_argument("--seeds", type=int, default=3)
    run.add_argument("--first-seed", type=int, default=0)
    run.add_argument("--noise", default=None, help="the oracle's noise (spectator loop --noise)")
    run.add_argument("--out", type=Path, default=Path("runs/online_loop"))
    run.add_argument("--work", type=Path, default=Path("data/online_loop"))
    run.add_argument("--quiet", action="store_true")
    run.add_argument(
        "--env-steps", type=int, default=None, help="shorter runs for a smoke test (not the study)"
    )
    report = sub.add_parser("report", help="tabulate the finished runs beside the baselines")
    report.add_argument("--out", type=Path, default=Path("runs/online_loop"))
    report.add_argument("--rl", type=Path, default=Path("runs/rl"))
    report.add_argument(
        "--page", type=Path, default=None,
        help="rewrite this page's online-loop-study section (docs/guide/loop.md)",
    )  # fmt: skip
    report.add_argument(
        "--plot", type=Path, default=None, help="draw the curves here (docs/guide/loop-study.png)"
    )
    report.add_argument(
        "--earlier", type=Path, default=Path("runs/online_loop-40k-tol0"),
        help="the first attempt's runs, shown below the study's",
    )  # fmt: skip
    report.add_argument(
        "--readme", type=Path, default=None, help="rewrite README.md's online-loop section too"
    )
    args = parser.parse_args(argv)
    if args.command == "report":
        from experiments.online_loop.report import page_section, plot_curves, write_report

        drawn = args.plot is not None and plot_curves(args.out, args.rl, args.plot)
        if args.page is None:
            print(write_report(args.out, args.rl))
            return 0
        from experiments.doc_sections import write_section

        link = None
        if drawn:
            link = Path(args.plot).resolve().relative_to(args.page.resolve().parent).as_posix()
        body = page_section(args.out, args.rl, link, args.earlier, EARLIER_ABOUT)
        command = (
            "python -m experiments.online_loop report --page docs/guide/loop.md "
            "--plot docs/guide/loop-study.png --readme README.md"
        )
        write_section(args.page, "online-loop-study", f"{body}\n\nFrom `{command}`.\n")
        if args.readme is not None:
            table = write_report(args.out, args.rl)
            write_section(args.readme, "online-loop", f"{table}\n\nFrom `{command}`.\n")
        print(body)
        return 0
    if args.env_steps is not None:
        RUN_SETTINGS["env_steps"] = args.env_steps
        RUN_SETTINGS["budget"] = min(RUN_SETTINGS["budget"], args.env_steps // 40)
        RUN_SETTINGS["retrain_every"] = min(RUN_SETTINGS["retrain_every"], RUN_SETTINGS["budget"])
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for task in args.tasks:
            for kind in args.kinds:
                done = run_one(
                    task, kind, seed, out=args.out, work=args.work, noise=args.noise,
                    quiet=args.quiet,
                )  # fmt: skip
                if done is None:
                    print(f"{task} {kind} s{seed:02d}: finished already, skipped")
                else:
                    print(
                        f"{task} {kind} s{seed:02d}: final oracle return "
                        f"{done['final_oracle_return']} with {done['labels']} labels, versions "
                        f"{done['versions']} ({done['wall_s']} s)"
                    )
                    shutil.rmtree(run_path(args.work, task, kind, seed) / "retrain", True)
    return 0
