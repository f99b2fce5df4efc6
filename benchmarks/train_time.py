"""Wall time to early stop for CSC models, from the sweep's own records.

Run: ``python -m benchmarks.train_time [--runs runs]`` after ``scripts/train_all.sh``.
Writes its section of docs/benchmarks.md. Each run records the seconds ``train_model``
took (epochs until early stopping or the epoch limit, validation included) while the sweep
ran two jobs at once, one torch thread each: the way this machine is meant to be used.
Targets (issue 4): ≤ 2 minutes on a 2D task, ≤ 20 minutes on Lunar Lander.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from benchmarks.report import machine_line, markdown_table, write_section

TARGET_S = {"lunar_lander": 1200.0}
DEFAULT_TARGET_S = 120.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs"))
    parser.add_argument("--arch", default="csc")
    args = parser.parse_args()
    rows = []
    for task_dir in sorted(p for p in args.runs.iterdir() if (p / args.arch).is_dir()):
        metrics = [
            json.loads(p.read_text())
            for p in sorted((task_dir / args.arch).glob("r*/metrics.json"))
        ]
        if not metrics:
            continue
        seconds = [m["train_seconds"] for m in metrics]
        per_epoch = [m["train_seconds"] / m["epochs_run"] for m in metrics]
        target = TARGET_S.get(task_dir.name, DEFAULT_TARGET_S)
        median = statistics.median(seconds)
        rows.append(
            [
                task_dir.name,
                str(len(metrics)),
                f"{median:.0f}",
                f"{min(seconds):.0f}–{max(seconds):.0f}",
                f"{statistics.median(m['epochs_run'] for m in metrics):.0f}",
                f"{statistics.median(per_epoch):.2f}",
                f"{target:.0f} {'met' if median <= target else 'missed'}",
            ]
        )
    header = [
        "task", "runs", "median s", "range s", "median epochs", "s / epoch", "target s",
    ]  # fmt: skip
    text = (
        f"## Training time to early stop (`python -m benchmarks.train_time`)\n\n"
        f"{machine_line()} {args.arch.upper()} runs of `scripts/train_all.sh`, two jobs at "
        "once with one torch thread each.\n\n" + markdown_table(header, rows)
    )
    print(text)
    write_section("train_time", text)


if __name__ == "__main__":
    main()
