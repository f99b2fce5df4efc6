"""The walkthrough's figures (docs/your-own-task.md, docs/benchmarks.md), from what
experiments/scripts/own_task.sh wrote under ``runs/own_task/lake/``.

    python -m experiments.own_task.report [--runs runs/own_task/lake] [--doc docs/your-own-task.md]
        [--benchmarks docs/benchmarks.md]

Sections (each between its ``<!-- BEGIN name -->`` / ``<!-- END name -->`` markers):
``own-task-train`` (training from the scripted labels and the served model's fit against the
best memoryless predictor), ``own-task-rl`` (the agents' true returns, also written to
docs/benchmarks.md as ``own_task_rl``) and ``own-task-retrain`` (the agent's own episodes,
the gate, the retrained model's fit).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import markdown_table
from benchmarks.report import write_section as write_benchmark
from experiments.doc_sections import write_section

__all__ = ["main", "retrain_section", "rl_section", "train_section"]

COMMAND = "experiments/scripts/own_task.sh"
REWARD_NAMES = {
    "oracle-h": "true reward, true bit appended",
    "oracle": "true reward, position only",
    "served": "served `lake-csc` v1, its h appended",
}


def _load(path: Path) -> Any:
    return json.loads(path.read_text()) if path.exists() else None


def _text(path: Path) -> str:
    return path.read_text() if path.exists() else ""


def _sem(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _g(x: float) -> str:
    return f"{x:.2g}" if abs(x) < 0.01 else f"{x:.3g}"


def train_section(runs: Path) -> str:
    metrics = _load(runs / "train/lake/csc/r00/metrics.json")
    score = _load(runs / "score-v1.json")
    log, collected = _text(runs / "train.log"), _text(runs / "collect.log").strip()
    if metrics is None or score is None:
        return "_Not run yet: `experiments/scripts/own_task.sh`._\n"
    wall = re.search(r"real\s+(\d+)m([\d.]+)s", log)
    wall_s = f"{int(wall[1]) * 60 + float(wall[2]):.0f} s" if wall else "–"
    split = re.search(r"(\d+) train / (\d+) validation / (\d+) test", log)
    sizes = "/".join(split.groups()) if split else "–"
    seconds = f"{metrics['train_seconds']:.0f} s ({wall_s})"
    returns = f"{_g(score['return_mse'])} ({score['return_variance']:.0f})"
    rows = [
        ["labelled episodes (train / validation / test)", sizes],
        ["epochs (best / run)", f"{metrics['best_epoch']} / {metrics['epochs_run']}"],
        ["training time, one thread (whole command)", seconds],
        ["test return MSE (returns 0 to 94)", _g(metrics["test_return_mse"])],
        [f"served per-step MSE, {score['episodes']:,} held-out episodes", _g(score["reward_mse"])],
        ["best memoryless predictor, same episodes", _g(score["memoryless_reward_mse"])],
        ["served / memoryless", f"{score['ratio_to_memoryless']:.2g}"],
        ["served return MSE (return variance)", returns],
    ]
    head = f"Collected: {collected}\n\n" if collected else ""
    return head + markdown_table(["", "lake-csc v1"], rows) + f"\nReproduce: `{COMMAND}`.\n"


def labels_section(path: Path) -> str:
    """The labels-needed benchmark (benchmarks/own_task_labels.py's JSON), in short."""
    data = _load(path)
    if data is None:
        return "_Not run yet: `python -m benchmarks.own_task_labels`._\n"
    memoryless = data["memoryless_reward_mse"]
    rows = []
    for n in sorted({r["labels"] for r in data["runs"]}):
        runs = [r for r in data["runs"] if r["labels"] == n]
        ok = [r for r in runs if r["status"] == "ok"]
        if not ok:
            rows.append([f"{n:,}", "refused", "", ""])
            continue
        ratio = np.array([r["held_out_reward_mse"] / memoryless for r in ok])
        span = f"{np.median(ratio):.2g} ({ratio.min():.2g}–{ratio.max():.2g})"
        seconds = f"{np.median([r['wall_seconds'] for r in ok]):.0f}"
        rows.append([f"{n:,}", span, f"{int((ratio <= 0.25).sum())}/{len(runs)}", seconds])
    header = ["labels", "per-step MSE ÷ memoryless, median (min–max)", "seeds ≤ ¼", "seconds"]
    return (
        markdown_table(header, rows)
        + f"\nSeeds 0–{len({r['seed'] for r in data['runs']}) - 1}; 2,000 held-out episodes;"
        " training time on one thread. Reproduce: `python -m benchmarks.own_task_labels`.\n"
    )


def _rl_rows(runs: Path) -> tuple[list[list[str]], dict[str, float]]:
    rows, means = [], {}
    for reward, name in REWARD_NAMES.items():
        summaries = [_load(p) for p in sorted((runs / "rl" / reward).glob("s*/summary.json"))]
        if not summaries:
            continue
        r = np.array([s["mean_return"] for s in summaries])
        g = np.array([s["greedy_mean_return"] for s in summaries])
        rate = np.median([s["env_steps_per_s"] for s in summaries])
        means[reward] = float(r.mean())
        sampled, greedy = f"{r.mean():.1f} ± {_sem(r):.1f}", f"{g.mean():.1f} ± {_sem(g):.1f}"
        span = f"{r.min():.1f}–{r.max():.1f}"
        rows.append([name, str(len(r)), sampled, greedy, span, "", f"{rate:.0f}"])
    ceiling = means.get("oracle-h")
    for row, reward in zip(rows, [k for k in REWARD_NAMES if k in means], strict=True):
        row[5] = f"{means[reward] / ceiling:.2f}" if ceiling else "–"
    return rows, means


def rl_section(runs: Path) -> str:
    rows, means = _rl_rows(runs)
    if not rows:
        return "_Not run yet: `experiments/scripts/own_task.sh`._\n"
    header = ["agent learns from", "seeds", "true return (sampled)", "greedy", "seed range",
              "÷ true bit", "env-steps/s"]  # fmt: skip
    first = _load(next((runs / "rl").glob("*/s00/summary.json")))
    best, machine = first["best_return"], first.get("machine", "machine not recorded")
    text = markdown_table(header, rows)
    text += (
        f"\nPPO, 100,000 steps, 8 environments; true return = the hidden reward's, mean over 50"
        f" evaluation episodes per seed (± SEM over seeds); the best possible is {best:.0f}."
        f" ÷ true bit: mean return over the agent with the true bit's.\n"
    )
    if {"served", "oracle-h", "oracle"} <= means.keys():
        ratio = means["served"] / means["oracle-h"]
        text += (
            f"\nTargets (issue 19): served ≥ 0.9 × true bit: {ratio:.2f}"
            f" ({'met' if ratio >= 0.9 else 'missed'}); clearly above the position-only agent:"
            f" {means['served']:.1f} against {means['oracle']:.1f}.\n"
        )
    return text + f"\n{machine.rstrip('.')}. Reproduce: `{COMMAND}`.\n"


def retrain_section(runs: Path) -> str:
    episodes = _load(runs / "agent-episodes.json")
    report = _load(runs / "retrain.json")
    if episodes is None or report is None:
        return "_Not run yet: `experiments/scripts/own_task.sh`._\n"
    data, gate, training = report["data"], report["gate"], report["training"]
    bags = data["bags"]
    sources = ", ".join(f"{n} {s}" for s, n in sorted(data["label_sources"].items()))
    refused = "nothing (dry run)" if gate["passed"] else "nothing (the gate refused)"
    published = f"v{report['version']}" if report["published"] else refused
    rows = [
        ["labels (by source)", f"{data['labels']:,} ({sources})"],
        ["split (train / validation / test)", f"{bags['train']} / {bags['val']} / {bags['test']}"],
        ["training", f"fine-tuned v{report['current_version']}: best epoch"
                     f" {training['best_epoch']} of {training['epochs_run']},"
                     f" {training['train_seconds']:.0f} s"],
        [f"gate: {gate['metric']} on the test split", f"v{gate['current_version']}"
                     f" {_g(gate['current'])}, candidate {_g(gate['candidate'])}"],
        ["published", published],
    ]  # fmt: skip
    lines = [
        f"The served agent (seed 0) ran {episodes['episodes']} episodes through"
        f" `RemoteReward(record=True)` against v{episodes['version']}; each was labelled afterwards"
        f" by its episode id (true return {episodes['true_return_mean']:.1f} ±"
        f" {episodes['true_return_std']:.1f}). Then `spectator retrain` (`retrain.json`):",
        "",
        markdown_table(["spectator retrain", "lake-csc"], rows),
    ]
    before, after = _load(runs / "agent-score-v1.json"), _load(runs / "agent-score-v2.json")
    if before and after:
        n = before["agent_episodes"]
        header = ["served model", "v1", f"v{after['version']}"]
        table = [
            ["1,000 held-out scripted episodes: per-step MSE", _g(before["reward_mse"]),
             _g(after["reward_mse"])],
            ["the same: return MSE", _g(before["return_mse"]), _g(after["return_mse"])],
            [f"the agent's {n} labelled episodes: return MSE", _g(before["agent_return_mse"]),
             _g(after["agent_return_mse"])],
            ["… of them paid more than 5 for a true return of 0",
             str(before["agent_paid_for_nothing"]), str(after["agent_paid_for_nothing"])],
        ]  # fmt: skip
        lines += [markdown_table(header, table)]
    return "\n".join(lines) + f"\nReproduce: `{COMMAND}`.\n"


def summary_section(runs: Path) -> str:
    """README's lines: the served model's fit and the agents' returns."""
    score = _load(runs / "score-v1.json")
    _, means = _rl_rows(runs)
    if score is None or not {"served", "oracle-h", "oracle"} <= means.keys():
        return "_Not run yet: `experiments/scripts/own_task.sh`._\n"
    header = ["from 1,000 labelled episodes", "figure"]
    table = [
        ["served per-step MSE ÷ the best memoryless one's", f"{score['ratio_to_memoryless']:.2g}"],
        ["PPO on the served reward, true return", f"{means['served']:.1f}"],
        ["PPO on the true reward with the true hidden bit", f"{means['oracle-h']:.1f}"],
        ["PPO on the true reward, position only", f"{means['oracle']:.1f}"],
    ]
    return markdown_table(header, table) + f"\nReproduce: `{COMMAND}` (best return: 94).\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/own_task/lake"))
    parser.add_argument("--doc", type=Path, default=Path("docs/your-own-task.md"))
    parser.add_argument("--benchmarks", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--readme", type=Path, default=Path("README.md"))
    args = parser.parse_args(argv)
    write_section(args.doc, "own-task-train", train_section(args.runs))
    write_section(args.doc, "own-task-labels", labels_section(args.runs / "labels.json"))
    rl = rl_section(args.runs)
    write_section(args.doc, "own-task-rl", rl)
    write_section(args.doc, "own-task-retrain", retrain_section(args.runs))
    body = "## Your own task: RL on the served reward (`experiments/scripts/own_task.sh`)\n\n"
    write_benchmark("own_task_rl", body + rl, args.benchmarks)
    write_section(args.readme, "own-task-summary", summary_section(args.runs))
    print(f"wrote {args.doc}, {args.benchmarks} and {args.readme}")


if __name__ == "__main__":
    main()
