"""Wall time to early stop for CSC models, from the sweep's own records and fresh runs.

Run: ``python -m benchmarks.train_time [--runs runs] [--fresh TASK ...] [--doc
docs/benchmarks.md]`` after ``experiments/scripts/train_all.sh``. Prints its section, and with
``--doc`` writes it into that page; a section written without ``--fresh`` keeps the page's
fresh-runs table as it was (``--fresh TASK ...`` remeasures it: minutes per 2D task, about
15 on Lunar Lander). Each run records the
seconds ``train_model`` took (epochs until early stopping or the epoch limit, validation included).
The sweep's runs shared the machine with whatever else ran then (sometimes a third job: their load
average is not recorded), so ``--fresh TASK`` also trains one CSC model of TASK now, with the task's
recipe and seed 0, into a temporary directory, and times it with the load average beside it: run it
with at most one other job on the machine, one torch thread each, the way this machine is meant to
be used. Targets: ≤ 2 minutes on a 2D task, ≤ 10 minutes on Lunar Lander (issue 20; it was 20).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.report import machine_line, markdown_table, write_section

TARGET_S = {"lunar_lander": 600.0}
DEFAULT_TARGET_S = 120.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs"))
    parser.add_argument("--arch", default="csc")
    parser.add_argument(
        "--fresh",
        nargs="*",
        default=[],
        metavar="TASK",
        help="also train one model of each TASK now (seed 0, the recipe) and time it",
    )
    parser.add_argument(
        "--doc",
        type=Path,
        help="write the section into this page (docs/benchmarks.md); without --fresh, the "
        "page's fresh-runs table is kept",
    )
    args = parser.parse_args()
    rows = []
    for task_dir in sorted(p for p in args.runs.iterdir() if (p / args.arch).is_dir()):
        metrics = [
            json.loads(p.read_text())
            for p in sorted((task_dir / args.arch).glob("r*/metrics.json"))
        ]
        if not metrics:
            continue
        together = sorted({_trained_with(m) for m in metrics})
        seconds = [m["train_seconds"] for m in metrics]
        shares = [_share(m) for m in metrics]
        per_epoch = [share / _epochs(m) for share, m in zip(shares, metrics, strict=True)]
        alone = all(_trained_with(m) == _starts(m) for m in metrics)
        median, share = statistics.median(seconds), statistics.median(shares)
        rows.append(
            [
                task_dir.name,
                str(len(metrics)),
                ", ".join(map(str, together)),
                f"{median:.0f}",
                f"{share:.0f}",
                f"{min(shares):.0f}–{max(shares):.0f}",
                f"{statistics.median(_epochs(m) for m in metrics):.0f}",
                f"{statistics.median(per_epoch):.2f}",
                _against_target(task_dir.name, median) if alone else "– (trained with others)",
            ]
        )
    header = [
        "task", "runs", "members trained together", "median wall s", "median s a run",
        "range s a run", "median epochs (all starts)", "s / epoch", "target s",
    ]  # fmt: skip
    text = (
        "## Training time to early stop (`python -m benchmarks.train_time --doc "
        "docs/benchmarks.md`)\n\n"
        f"{machine_line()} {args.arch.upper()} runs of `experiments/scripts/train_all.sh`, "
        "two jobs at once with one torch thread each. A run's starts train together as "
        "members of one batched model, and `--repeats K` trains K repeats' starts together "
        "(the members column: how many trained at once); their wall time is the batch's, so "
        "a run's seconds are its share of it (wall × its starts ÷ members together), the "
        "seconds an epoch likewise, and the target (a run's own wall time) is read only "
        "where a run trained alone.\n\n" + markdown_table(header, rows)
    )
    if args.fresh:
        text += "\n\n" + fresh_runs(args.fresh, args.arch)
    elif args.doc is not None:
        kept = _kept_fresh_table(args.doc, args.arch)
        if kept:
            text += "\n\n" + kept
    print(text)
    if args.doc is not None:
        write_section("train_time", text, args.doc)


def _kept_fresh_table(doc: Path, arch: str) -> str | None:
    """The fresh-runs table of the page's current section (from its heading to the section's
    end), or None where the page has none."""
    if not doc.is_file():
        return None
    page = doc.read_text(encoding="utf-8")
    begin, end = "<!-- BEGIN train_time -->", "<!-- END train_time -->"
    if begin not in page or end not in page:
        return None
    section = page[page.index(begin) + len(begin) : page.index(end)]
    heading = f"Fresh {arch.upper()} runs (`--fresh"
    if heading not in section:
        return None
    return section[section.index(heading) :].strip()


def _against_target(task: str, seconds: float) -> str:
    target = TARGET_S.get(task, DEFAULT_TARGET_S)
    return f"{target:.0f} {'met' if seconds <= target else 'missed'}"


def _start_records(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    """A run's records of its starts: ``starts`` where the recipe trains several, else the run."""
    return list(metrics.get("starts", [metrics]))


def _starts(metrics: dict[str, Any]) -> int:
    """How many starts a run trained (the recipe's restarts; 1 for most)."""
    return len(_start_records(metrics))


def _trained_with(metrics: dict[str, Any]) -> int:
    """How many members trained at once in a run's batch: its own starts, or, with ``spectator
    train --repeats K``, every start of the K repeats (``trained_with``; absent: its starts)."""
    return int(metrics.get("trained_with", _starts(metrics)))


def _share(metrics: dict[str, Any]) -> float:
    """A run's share of its batch's wall time: its starts' part of the members together."""
    return float(metrics["train_seconds"]) * _starts(metrics) / _trained_with(metrics)


def _epochs(metrics: dict[str, Any]) -> int:
    """Epochs trained in a run: over all its starts where the recipe trains several."""
    return sum(s["epochs_run"] for s in _start_records(metrics))


def fresh_runs(tasks: list[str], arch: str) -> str:
    """Trains one model per task now and tabulates its wall time and the load around it."""
    rows = []
    for task in tasks:
        before = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as out:
            subprocess.run(
                ["spectator", "train", "--task", task, "--model", arch, "--repeats", "1",
                 "--out", out, "--quiet"],
                check=True,
                env={**os.environ, "OMP_NUM_THREADS": "1", "SPECTATOR_TORCH_THREADS": "1"},
            )  # fmt: skip
            metrics = json.loads(next(Path(out).glob("**/metrics.json")).read_text())
        after = os.getloadavg()[0]
        seconds = metrics["train_seconds"]
        rows.append(
            [
                task,
                f"{seconds:.0f}",
                str(_epochs(metrics)),
                f"{seconds / _epochs(metrics):.2f}",
                f"{metrics['test_reward_mse']:.3g}",
                f"{before:.1f} → {after:.1f}",
                _against_target(task, seconds),
            ]
        )
    header = [
        "task", "s", "epochs", "s / epoch", "test reward MSE", "load average (1 min)", "target s",
    ]  # fmt: skip
    return (
        f"Fresh {arch.upper()} runs (`--fresh {' '.join(tasks)}`): seed 0, the task's recipe, "
        "one torch thread, "
        "while at most one other job ran:\n\n" + markdown_table(header, rows)
    )


if __name__ == "__main__":
    main()
