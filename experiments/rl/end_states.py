"""Where a 2D-task agent's episodes ended: what an agent that stopped earning did instead.

Holds :func:`end_state_row`, :func:`end_state_table` and :func:`main`
(``python -m experiments.rl.end_states RUN_DIR ... [--last 100] [--doc docs/paper/rl.md]``).

Reads the ``end_state`` (``[x, y]``) and ``end_hidden`` (the oracle's hidden state: Charger's
banked charge) columns of each run's ``episodes.csv`` (runs written before those columns
existed have none, and are refused with a message). Over a run's last ``--last`` episodes it
counts those that earned less than ``--earned`` oracle return and says where they ended: in
the treasure (the fixed one of Timer, Key and Charger; Moving's moves, so its runs count
there only by chance), at a wall (within 0.02 of an edge of the unit square), in Charger's
charging zone (``y <= 0.3``) or elsewhere; and the mean charge banked, for the failed and the
other episodes.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments.doc_sections import write_section
from experiments.rl.experiment import read_episodes
from experiments.rl.oracle_monitor import EpisodeRecord
from spectator.tasks.nav_layout import CHARGE_ZONE_MAX_Y, TREASURE

__all__ = ["PLACES", "end_state_row", "end_state_table", "main", "place"]

WALL = 0.02
PLACES = ("treasure", "wall", "charging zone", "elsewhere")


def place(x: float, y: float) -> str:
    """Where a final position lies: the first of :data:`PLACES` that holds it."""
    if TREASURE.contains(x, y):
        return "treasure"
    if min(x, y, 1.0 - x, 1.0 - y) <= WALL:
        return "wall"
    if y <= CHARGE_ZONE_MAX_Y:
        return "charging zone"
    return "elsewhere"


def _mean_charge(episodes: list[EpisodeRecord]) -> str:
    return f"{np.mean([e.end_hidden[0] for e in episodes]):.2f}" if episodes else "–"


def end_state_row(directory: Path, last: int = 100, earned: float = 1.0) -> str:
    """One markdown row: the failed episodes among the last ``last`` and where they ended."""
    episodes = read_episodes(directory)[-last:]
    if not episodes or any(len(e.end_state) < 2 or not e.end_hidden for e in episodes):
        raise ValueError(
            f"{directory}/episodes.csv does not record where episodes ended (written before "
            "the end_state and end_hidden columns): rerun the seed to get them"
        )
    failed = [e for e in episodes if e.oracle_return < earned]
    counts = {p: 0 for p in PLACES}
    for e in failed:
        counts[place(*e.end_state[:2])] += 1
    others = [e for e in episodes if e.oracle_return >= earned]
    return (
        f"| {directory} | {len(failed)} of {len(episodes)} | "
        + " | ".join(str(counts[p]) for p in PLACES)
        + f" | {_mean_charge(failed)} | {_mean_charge(others)} |"
    )


def end_state_table(directories: Sequence[Path], last: int = 100, earned: float = 1.0) -> str:
    """A markdown table of :func:`end_state_row` for each run."""
    header = (
        f"| run | episodes under {earned:g} oracle return (of the last {last}) | "
        + " | ".join(f"of those, ended: {p}" for p in PLACES)
        + " | their charge banked (mean) | the other episodes' charge banked |"
    )
    rule = "|" + "---|" * (4 + len(PLACES))
    rows = [end_state_row(d, last, earned) for d in directories]
    return "\n".join([header, rule, *rows]) + "\n"


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.rl.end_states",
        description="Where the episodes of 2D-task RL runs ended, for those that earned "
        "(almost) nothing: treasure, wall, charging zone or elsewhere.",
    )
    parser.add_argument("runs", type=Path, nargs="+", help="run directories (…/sNN)")
    parser.add_argument("--last", type=int, default=100, help="episodes at the end of a run")
    parser.add_argument("--earned", type=float, default=1.0, help="below this: failed")
    parser.add_argument("--doc", type=Path, help="replace the end-states section of this page")
    args = parser.parse_args(argv)
    if args.last < 1:
        parser.error("--last must be at least 1")
    try:
        table = end_state_table(args.runs, args.last, args.earned)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    print(table, end="")
    if args.doc is not None:
        runs = " ".join(str(r) for r in args.runs)
        write_section(
            args.doc,
            "end-states",
            f"From `python -m experiments.rl.end_states {runs} --last {args.last} "
            f"--doc {args.doc}`:\n\n{table}",
        )


if __name__ == "__main__":
    main()
