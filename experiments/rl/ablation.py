"""Which half of a learnt reward source an agent fails on: its reward or its state.

A learnt source gives the agent two things: the model's reward and the model's state
appended to the observation. An *ablation* swaps one of them for the oracle's, in-process
(``spectator.training.LocalReward`` on the task's oracle-rewarded environment, wrapped in
:class:`~experiments.rl.swapped_source.SwappedSource`):

- ``oracle-state``: the model's reward; the agent observes ``[s ; oracle hidden state]``
  (what the oracle agent sees) instead of the model's state.
- ``oracle-reward``: the oracle's reward; the agent observes the model's state (``h``,
  ``hc`` or ``htc``, as ``--observe`` says), as an agent on the learnt source does.

If the agents of one ablation fail as those on the learnt source do and the other's do not,
the failure is in the half the first one kept. Runs go to
``<out>/<task>/<reward>[-<observe>]-local-<swap>/sNN`` with the files of any RL run
(``experiments.rl.experiment``); finished seeds are skipped.

Run: ``python -m experiments.rl.ablation --task charger --swap oracle-reward --observe htc
--seeds 10 --jobs 2``; then ``python -m experiments.rl.ablation --report --doc docs/paper/rl.md``
writes the per-seed table (with the oracle agent and the learnt sources from ``runs/rl``)
into the page's ``ablation`` section.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from collections.abc import Sequence
from pathlib import Path

from experiments.doc_sections import write_section
from experiments.rl.curves import (
    COLLAPSED_SHARE,
    FELL_BACK_HEADER,
    SOURCE_LABELS,
    _label,
    _source_rank,
    collect_runs,
    fell_back,
    final_stats,
)
from experiments.rl.experiment import (
    LEARNT_REWARDS,
    FinishedRunConflictError,
    RLRunSpec,
    RunFinishedError,
    final_return,
    run_experiment,
)
from experiments.rl.swapped_source import SWAPS, Swap, SwappedSource
from spectator.client.wire import OBSERVE_CHOICES

__all__ = ["SWAPS", "Swap", "SwappedSource", "ablation_table"]

SWAP_LABELS = {
    "oracle-state": "model's reward, oracle's state",
    "oracle-reward": "oracle's reward, model's state",
}


def _run_one(spec: RLRunSpec) -> tuple[bool, str]:
    """Runs one ablation seed: ``(refused, the line to print)``."""
    try:
        summary = run_experiment(spec)
    except RunFinishedError:
        return False, f"{spec.directory}: finished already, skipped"
    except FinishedRunConflictError as exc:
        return True, f"refused: {exc}: give runs with other settings their own --out"
    return False, f"{spec.directory}: final oracle return {summary['final_oracle_return']:.1f}"


def ablation_table(
    ablations: Path, runs: Path, task: str | None = None, baseline: Path | None = None
) -> str:
    """Per-seed final oracle returns of every ablation under ``ablations``, beside the oracle
    agent and the learnt sources of the same tasks under ``runs`` (with five seeds or more;
    the oracle agent from ``baseline`` where ``runs`` has none, as ``curves --baseline-runs``),
    how many seeds ended below the collapse line of ``experiments.rl.curves`` and how many fell
    back after learning (:func:`~experiments.rl.curves.fell_back`)."""
    swapped = collect_runs(ablations)
    base = collect_runs(runs)
    if baseline is not None:
        oracle = {k: r for k, r in collect_runs(baseline).items() if k[1] == "oracle"}
        base = {**oracle, **base}  # the oracle agent of ``runs`` itself, where it has one
    tasks = sorted({t for t, _ in swapped if task in (None, t)})
    lines = [
        "| task | reward source | final oracle return per seed | mean ± SEM | share of the "
        f"oracle agent's | seeds below {COLLAPSED_SHARE:.2f} of the oracle agent's mean | "
        f"{FELL_BACK_HEADER} |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in tasks:
        if (t, "oracle") not in base:
            continue
        oracle_mean = final_stats(base[(t, "oracle")])[0]
        floor = COLLAPSED_SHARE * oracle_mean
        in_task = sorted((s for bt, s in base if bt == t), key=lambda s: (_source_rank(s), s))
        rows = [(s, base[(t, s)], _label(s)) for s in in_task]
        rows = [r for r in rows if len(r[1]) >= 5 and r[0] != "oracle-no-hidden"]
        for (st, source), returns in sorted(swapped.items()):
            if st == t:
                learnt, swap = source.rsplit("-local-", 1)
                # With the oracle's state, what the model's would have been is beside the point.
                name = (
                    f"{SOURCE_LABELS[learnt.split('-')[0]]} (local)"
                    if swap == "oracle-state"
                    else _label(learnt + "-local")
                )
                rows.append((source, returns, f"{name}: {SWAP_LABELS[swap]}"))
        for _, returns, label in rows:
            finals = [final_return(list(r)) for r in returns]
            mean, sem, n = final_stats(returns)
            lines.append(
                f"| {t} | {label} | {', '.join(f'{f:.1f}' for f in finals)} | "
                f"{mean:.1f} ± {sem:.1f} (n={n}) | {mean / oracle_mean:.2f} | "
                f"{sum(f < floor for f in finals)} of {n} | "
                f"{sum(fell_back(r, oracle_mean) for r in returns)} of {n} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.rl.ablation", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--task", default="charger", help="a 2D task (default charger)")
    parser.add_argument("--reward", default="csc", choices=LEARNT_REWARDS)
    parser.add_argument("--swap", choices=SWAPS, help="what the oracle replaces")
    parser.add_argument("--observe", default="h", choices=OBSERVE_CHOICES)
    parser.add_argument("--checkpoint", type=Path, help="default: the shipped model")
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument(
        "--episodes", type=int, help="default: Early et al. 2022, appendix F (400 on 2D tasks)"
    )
    parser.add_argument("--jobs", type=int, default=2, help="runs at once, one core each")
    parser.add_argument("--out", type=Path, default=Path("runs/rl-ablation"))
    parser.add_argument("--runs", type=Path, default=Path("runs/rl"), help="for --report")
    parser.add_argument(
        "--baseline-runs", type=Path, help="for --report: the oracle agent's runs if not in --runs"
    )
    parser.add_argument("--report", action="store_true", help="print (or --doc) the table")
    parser.add_argument("--doc", type=Path, help="with --report: write its ablation section")
    args = parser.parse_args(argv)
    if args.report:
        table = ablation_table(args.out, args.runs, baseline=args.baseline_runs)
        command = f"python -m experiments.rl.ablation --report --out {args.out} --runs {args.runs}"
        if args.baseline_runs is not None:
            command += f" --baseline-runs {args.baseline_runs}"
        if args.doc is None:
            print(table)
            return
        write_section(args.doc, "ablation", f"{table}\n\nFrom `{command}`.")
        print(f"wrote the ablation section of {args.doc}")
        return
    if args.swap is None:
        parser.error("--swap is required (or --report)")
    specs = [
        RLRunSpec(
            task=args.task,
            reward=args.reward,
            seed=seed,
            out=args.out,
            episodes=args.episodes,
            via="local",
            observe=args.observe,
            checkpoint=args.checkpoint,
            swap=args.swap,
        )
        for seed in range(args.first_seed, args.first_seed + args.seeds)
    ]
    refused = 0
    with multiprocessing.get_context("spawn").Pool(max(1, args.jobs)) as pool:
        for was_refused, line in pool.imap(_run_one, specs):
            refused += was_refused
            print(line, file=sys.stderr if was_refused else sys.stdout, flush=True)
    if refused:
        parser.exit(2, f"{refused} of {len(specs)} runs refused (above)\n")


if __name__ == "__main__":
    main()
