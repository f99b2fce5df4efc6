"""``python -m experiments.label_efficiency run|report``: see the package's docstring."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.label_efficiency.labellers import FLIP
from experiments.label_efficiency.study import (
    BUDGETS,
    KINDS,
    MEMBERS,
    OUT,
    STRATEGIES,
    TASKS,
    run,
)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.label_efficiency")
    sub = parser.add_subparsers(dest="command", required=True)
    one = sub.add_parser("run", help="one run of the study over its budgets (resumable)")
    one.add_argument("--task", choices=TASKS, required=True)
    one.add_argument("--kind", choices=KINDS, required=True)
    one.add_argument("--strategy", choices=STRATEGIES, required=True)
    one.add_argument("--seed", type=int, default=0)
    one.add_argument("--budgets", type=int, nargs="+", default=list(BUDGETS))
    one.add_argument("--out", type=Path, default=OUT)
    one.add_argument("--data", type=Path, default=Path("data/le"))
    one.add_argument(
        "--save", type=int, nargs="*", default=[], help="budgets whose ensemble to save"
    )
    one.add_argument(
        "--forget-bias",
        type=float,
        help="start the members' LSTMs from this forget-gate bias (default: the recipe's)",
    )
    one.add_argument(
        "--spare",
        type=int,
        default=0,
        help="train this many members more at each budget and keep the ones that agree most "
        "on the pool (default 0: the members trained are the ensemble)",
    )
    one.add_argument(
        "--max-batch",
        type=int,
        help="cap every budget's batch size at this (default: the user-task rule's, "
        "label_batch_size, uncapped)",
    )
    one.add_argument(
        "--members",
        type=int,
        default=MEMBERS,
        help=f"members of each budget's ensemble (default {MEMBERS})",
    )
    one.add_argument(
        "--huber",
        type=float,
        help="train on the Huber return loss, quadratic within this many training-return "
        "stds and linear beyond (default: the squared error)",
    )
    one.add_argument(
        "--max-epochs",
        type=int,
        help="train each budget for at most this many epochs, the cosine learning-rate decay "
        "stretched to match (default: the task's CSC recipe's)",
    )
    one.add_argument(
        "--flip",
        type=float,
        default=FLIP,
        help="return labels only: the fraction of labels that are another episode's return "
        f"(default {FLIP}, the paper's label noise; 0: the oracle's own returns)",
    )
    one.add_argument(
        "--clean",
        type=float,
        help="return labels only: train each budget twice, the second time without the labels "
        "whose residual under the first ensemble is beyond this many robust scales "
        "(study.suspect_labels; default: train once on every label)",
    )
    var = sub.add_parser(
        "variant", help="one run of another rule for picking return labels (variants.py)"
    )
    var.add_argument("--rule", required=True, choices=("base", "random", "half", "mix", "cover"))
    var.add_argument("--task", choices=TASKS, required=True)
    var.add_argument("--seed", type=int, default=0)
    var.add_argument("--budgets", type=int, nargs="+", default=[50, 100, 200, 400])
    var.add_argument("--data", type=Path, default=Path("data/le"))
    where = sub.add_parser(
        "where", help="one task and seed: the per-step error by kind of step (where.py)"
    )
    where.add_argument("--task", choices=TASKS, required=True)
    where.add_argument("--seed", type=int, default=0)
    where.add_argument("--budgets", type=int, nargs="+", default=[400, 2000])
    where.add_argument("--data", type=Path, default=Path("data/le"))
    where.add_argument("--out", type=Path, default=Path("runs/label_efficiency_where"))
    where.add_argument(
        "--flip",
        type=float,
        default=0.0,
        help="the return labeller's noise (default 0: the oracle's own returns)",
    )
    again = sub.add_parser(
        "recheck",
        help="one task and seed: how many wrong labels the residuals' ranking finds (recheck.py)",
    )
    again.add_argument("--task", choices=TASKS, required=True)
    again.add_argument("--seed", type=int, default=0)
    again.add_argument("--labels", type=int, default=400)
    again.add_argument("--data", type=Path, default=Path("data/le"))
    again.add_argument("--out", type=Path, default=Path("runs/label_efficiency_recheck"))
    rep = sub.add_parser("report", help="write docs/guide/label-efficiency.md and its plots")
    rep.add_argument("--runs", type=Path, default=OUT)
    rep.add_argument("--docs", type=Path, default=Path("docs/guide"))
    rep.add_argument("--readme", type=Path, help="also write its summary section there")
    args = parser.parse_args()
    if args.command == "run":
        budgets = tuple(sorted(set(args.budgets)))
        run(
            args.task,
            args.kind,
            args.strategy,
            args.seed,
            budgets,
            args.out,
            args.data,
            tuple(args.save),
            forget_bias=args.forget_bias,
            spare=args.spare,
            max_batch=args.max_batch,
            members=args.members,
            huber=args.huber,
            max_epochs=args.max_epochs,
            flip=args.flip,
            clean=args.clean,
        )
    elif args.command == "variant":
        from experiments.label_efficiency.variants import run_rule

        run_rule(args.rule, args.task, args.seed, tuple(sorted(set(args.budgets))), data=args.data)
    elif args.command == "where":
        from experiments.label_efficiency.where import where_run

        where_run(args.task, args.seed, tuple(args.budgets), args.out, args.data, flip=args.flip)
    elif args.command == "recheck":
        from experiments.label_efficiency.recheck import recheck_run

        recheck_run(args.task, args.seed, args.labels, args.out, args.data)
    else:
        from experiments.label_efficiency.report import write_report

        write_report(args.runs, args.docs, args.readme)


if __name__ == "__main__":
    main()
