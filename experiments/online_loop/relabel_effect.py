"""A changed model under a learning agent: the loop with and without relabelling its replay
buffer when a version lands.

``python -m experiments.online_loop.relabel_effect [--task key] [--kind return] [--seeds 3]``
runs the study's loop (:func:`experiments.online_loop.study.run_one`, return labels or
preferences) twice per seed, the same seed, once relabelling the buffer through
``POST /v1/rewards`` with the new version (the default of ``spectator loop``) and once
keeping the transitions as they were scored (``--no-relabel``), and prints, per arm, the
final oracle return (mean ± SEM over seeds) and how stale the buffer was at each version
change: the mean |r_old − r_new| of its rewards and |h_old − h_new| of its appended hidden
states (both arms log them; only one rewrites them). Resumable like the study
(``runs/online_loop/<task>/<kind>`` and ``<kind>-no-relabel``).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from experiments.online_loop.study import RUN_SETTINGS, run_one, summary_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="key", choices=("key", "charger", "timer"))
    parser.add_argument("--kind", default="return", choices=("return", "preference"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("runs/online_loop"))
    parser.add_argument("--work", type=Path, default=Path("data/online_loop"))
    parser.add_argument("--env-steps", type=int, default=None, help="shorter, for a smoke test")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.env_steps is not None:
        RUN_SETTINGS["env_steps"] = args.env_steps
        RUN_SETTINGS["budget"] = min(RUN_SETTINGS["budget"], args.env_steps // 40)
        RUN_SETTINGS["retrain_every"] = min(RUN_SETTINGS["retrain_every"], RUN_SETTINGS["budget"])
    for seed in range(args.seeds):
        for relabel in (True, False):
            run_one(
                args.task, args.kind, seed, out=args.out, work=args.work, noise=None,
                quiet=args.quiet, relabel=relabel,
            )  # fmt: skip
    for arm, relabel in (("relabelled", True), ("not relabelled", False)):
        kind = args.kind if relabel else f"{args.kind}-no-relabel"
        runs = [
            json.loads(summary_path(args.out, args.task, kind, s).read_text())
            for s in range(args.seeds)
        ]
        finals = [r["final_oracle_return"] for r in runs]
        sem = statistics.stdev(finals) / len(finals) ** 0.5 if len(finals) > 1 else 0.0
        changes = [c for r in runs for c in r["buffer_changes"] if c["reward_change"] is not None]
        reward = statistics.fmean(c["reward_change"] for c in changes) if changes else float("nan")
        hidden = [c["hidden_change"] for c in changes if c["hidden_change"] is not None]
        print(
            f"{args.task}, buffer {arm}: final oracle return {statistics.fmean(finals):.2f} ± "
            f"{sem:.2f} (n={len(finals)}); at the {len(changes)} version changes the buffer's "
            f"rewards were off by {reward:.4f} and its h by "
            f"{statistics.fmean(hidden) if hidden else float('nan'):.4f} on average"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
