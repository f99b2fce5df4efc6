"""Time to generate each dataset at the paper's size (targets: a 5000-bag 2D dataset in under
2 minutes, the Lunar Lander dataset in under 30 minutes, on this machine).

Run: ``python -m benchmarks.dataset_generation [--lunar]``. The 2D and toy datasets are generated
afresh (in memory, seed 0); Lunar Lander (≈5 minutes of Box2D) only with ``--lunar``, otherwise its
row is read from the ``wall_time_s`` that ``spectator data generate`` recorded in
``data/lunar_lander.json`` (marked as such). Writes its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from benchmarks.report import machine_line, markdown_table, write_section
from spectator.training.datasets import generate_dataset

TASKS = ("toggle_switch", "push_switch", "dial", "key", "moving", "timer", "charger")
TARGET_S = {"lunar_lander": 1800.0}
DEFAULT_TARGET_S = 120.0


def _row(task: str, seconds: float, bags: int, tried: int, source: str) -> list[str]:
    target = TARGET_S.get(task, DEFAULT_TARGET_S)
    verdict = "met" if seconds <= target else "missed"
    return [task, f"{bags:,}", f"{tried:,}", f"{seconds:.1f}", f"{target:.0f} {verdict}", source]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lunar", action="store_true", help="also generate Lunar Lander")
    parser.add_argument("--data", type=Path, default=Path("data"))
    args = parser.parse_args()
    rows = []
    for task in (*TASKS, "lunar_lander") if args.lunar else TASKS:
        t0 = time.perf_counter()
        ds = generate_dataset(task, seed=0)
        seconds = time.perf_counter() - t0
        tried = int(ds.metadata.get("trajectories_simulated", len(ds)))
        rows.append(_row(task, seconds, len(ds), tried, "this run"))
        print(rows[-1], flush=True)
    if not args.lunar:
        sidecar = args.data / "lunar_lander.json"
        if sidecar.exists():
            meta = json.loads(sidecar.read_text())
            rows.append(
                _row(
                    "lunar_lander",
                    float(meta["wall_time_s"]),
                    int(meta["n_bags"]),
                    int(meta.get("trajectories_simulated", meta["n_bags"])),
                    f"recorded by `spectator data generate` at {meta.get('created_at')}",
                )
            )
    header = ["task", "bags", "trajectories simulated", "seconds", "target s", "source"]
    text = (
        "## Dataset generation (`python -m benchmarks.dataset_generation`)\n\n"
        f"{machine_line()} Seed 0, the paper's sizes, one process.\n\n"
        + markdown_table(header, rows)
    )
    print(text)
    write_section("dataset_generation", text)


if __name__ == "__main__":
    main()
