"""The online-loop study's table: each task and label form against the baselines.

``python -m experiments.online_loop report`` writes ``runs/online_loop/results.json`` and
``results.csv`` and prints a markdown table: the loop's final oracle return (mean ± SEM
over seeds, the last 50 episodes of each) with the labels it used, beside the oracle agent
with its hidden state and the offline pipeline (CSC from 5,000 random bags, served), both
from the RL sweep's runs (``runs/rl/<task>/<source>/sNN/summary.json``), and the loop's
return as a fraction of the oracle agent's (the issue's target: 0.9 with at most 1,000
labels).
"""

from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path
from typing import Any

__all__ = ["write_report"]


def _mean_sem(values: list[float]) -> tuple[float | None, float | None, int]:
    if not values:
        return None, None, 0
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else 0.0
    return statistics.fmean(values), sem, len(values)


def _baseline(rl: Path, task: str, source: str) -> list[float]:
    found = sorted((rl / task / source).glob("s*/summary.json"))
    return [float(json.loads(p.read_text())["final_oracle_return"]) for p in found]


def _shown(mean: float | None, sem: float | None, n: int) -> str:
    return "–" if mean is None else f"{mean:.1f} ± {sem:.1f} (n={n})"


def write_report(out: Path, rl: Path) -> str:
    rows: list[dict[str, Any]] = []
    for task_dir in sorted(p for p in out.iterdir() if p.is_dir()) if out.is_dir() else []:
        task = task_dir.name
        oracle = _mean_sem(_baseline(rl, task, "oracle"))
        offline = _mean_sem(_baseline(rl, task, "csc-http"))
        for kind_dir in sorted(p for p in task_dir.iterdir() if p.is_dir()):
            runs = [json.loads(p.read_text()) for p in sorted(kind_dir.glob("s*/summary.json"))]
            if not runs:
                continue
            loop = _mean_sem([r["final_oracle_return"] for r in runs])
            labels = _mean_sem([float(r["labels"]) for r in runs])
            fraction = None if loop[0] is None or not oracle[0] else loop[0] / oracle[0]
            rows.append(
                {
                    "task": task,
                    "kind": kind_dir.name,
                    "seeds": loop[2],
                    "loop_return": loop[0],
                    "loop_sem": loop[1],
                    "labels": labels[0],
                    "oracle_return": oracle[0],
                    "oracle_sem": oracle[1],
                    "oracle_seeds": oracle[2],
                    "offline_return": offline[0],
                    "offline_sem": offline[1],
                    "offline_seeds": offline[2],
                    "fraction_of_oracle": fraction,
                }
            )
    if out.is_dir():
        (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
        with (out / "results.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["task"])
            writer.writeheader()
            writer.writerows(rows)
    lines = [
        "| task | label form | loop, final oracle return | labels used | oracle agent + hidden "
        "state | offline CSC (5,000 bags) | loop ÷ oracle |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "–" if r["fraction_of_oracle"] is None else f"{r['fraction_of_oracle']:.2f}"
        lines.append(
            f"| {r['task']} | {r['kind']} | {_shown(r['loop_return'], r['loop_sem'], r['seeds'])} "
            f"| {r['labels']:.0f} | "
            f"{_shown(r['oracle_return'], r['oracle_sem'], r['oracle_seeds'])} | "
            f"{_shown(r['offline_return'], r['offline_sem'], r['offline_seeds'])} | {ratio} |"
        )
    return "\n".join(lines)
