"""What hidden state an ensemble's reward should give an agent: the table of
``experiments/scripts/ensemble_rl.sh``'s runs.

Run: ``python -m experiments.rl.ensemble_hidden [--runs runs/rl-ensemble] [--page PATH]``.
Reads ``<runs>/<task>/csc-local/sNN`` (the ensemble's mean reward, every member's h
appended: K·H numbers, as the service sends), ``<runs>/<task>/csc-local-first/sNN`` (the
same reward, member 0's h alone: H numbers) and ``<runs>/member0/<task>/csc-local/sNN``
(member 0's own reward and h), with ``runs/rl/<task>/oracle`` (the oracle's reward and its
true hidden state) for scale, and writes the section ``ensemble_hidden`` of the page
(default docs/guide/uncertainty.md). Each figure is a run's final oracle return (the mean of
its last 50 episodes), mean ± SEM over seeds; ÷ oracle is that over the oracle agent's.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

from experiments.doc_sections import write_section

__all__ = ["SOURCES", "hidden_table", "main", "read_finals"]

#: (label, path under the runs root, with {task}), in the table's order.
SOURCES: tuple[tuple[str, str], ...] = (
    ("ensemble's mean reward, every member's h (K·H, as served)", "{task}/csc-local"),
    ("ensemble's mean reward, member 0's h alone (H)", "{task}/csc-local-first"),
    ("member 0's own reward and h (one model)", "member0/{task}/csc-local"),
)


def read_finals(folder: Path) -> list[float]:
    """The final oracle returns of the finished seeds (``sNN/summary.json``) in ``folder``."""
    return [
        float(json.loads(p.read_text())["final_oracle_return"])
        for p in sorted(folder.glob("s[0-9]*/summary.json"))
    ]


def _cell(finals: list[float]) -> str:
    if not finals:
        return "–"
    mean = statistics.fmean(finals)
    sem = statistics.stdev(finals) / len(finals) ** 0.5 if len(finals) > 1 else 0.0
    return f"{mean:.1f} ± {sem:.1f}"


def hidden_table(runs: Path, oracle_runs: Path, tasks: list[str]) -> tuple[str, dict[str, Any]]:
    """The section's markdown and its figures ({task: {label: finals}})."""
    figures: dict[str, Any] = {}
    rows = []
    for task in tasks:
        oracle = read_finals(oracle_runs / task / "oracle")
        figures[task] = {"oracle": oracle}
        for label, pattern in SOURCES:
            finals = read_finals(runs / pattern.format(task=task))
            figures[task][label] = finals
            ratio = (
                f"{statistics.fmean(finals) / statistics.fmean(oracle):.2f}"
                if finals and oracle and statistics.fmean(oracle) > 0
                else "–"
            )
            rows.append(f"| {task} | {label} | {len(finals)} | {_cell(finals)} | {ratio} |")
        rows.append(f"| {task} | oracle reward, true hidden state | {len(oracle)} | "
                    f"{_cell(oracle)} | 1.00 |")  # fmt: skip
    body = "\n".join(
        [
            "DoubleDQN at the paper's settings (400 episodes), in-process, final oracle return "
            "(mean of the last 50 episodes), mean ± SEM over seeds. Reproduce: "
            "`experiments/scripts/ensemble_rl.sh`, then `python -m experiments.rl."
            "ensemble_hidden`.",
            "",
            "| task | agent learns from | seeds | final oracle return | ÷ oracle |",
            "|---|---|---|---|---|",
            *rows,
        ]
    )
    return body, figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/rl-ensemble"))
    parser.add_argument("--oracle-runs", type=Path, default=Path("runs/rl"))
    parser.add_argument("--tasks", nargs="+", default=["key", "charger"])
    parser.add_argument("--page", type=Path, default=Path("docs/guide/uncertainty.md"))
    args = parser.parse_args()
    body, figures = hidden_table(args.runs, args.oracle_runs, args.tasks)
    (args.runs / "ensemble_hidden.json").write_text(json.dumps(figures, indent=2) + "\n")
    write_section(args.page, "ensemble_hidden", body)
    print(body)


if __name__ == "__main__":
    main()
