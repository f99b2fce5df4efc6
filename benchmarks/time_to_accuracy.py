"""How long one CSC run takes to reach the accuracy docs/paper/results.md holds it to.

Run: ``python -m benchmarks.time_to_accuracy [--tasks timer moving charger] [--seeds 0]
[--out docs/benchmarks.md]``. Needs ``data/<task>.npz`` (``spectator data generate <task>``).
Each run's outcome is kept as ``runs/benchmarks/time_to_accuracy/<task>-s<seed>.json`` (with
where and when it ran), and the section is written from every outcome kept there, so tasks
can be measured one at a time (``--report`` writes it without training anything).

Each run is what ``spectator train --task T --model csc --repeats 1`` trains (repeat 0's split,
the task's recipe, its starts trained together as members, one torch thread), with one thing
added: whenever a start's validation figure improves, the run's current pick (the start with
the best validation figure so far, as the run would keep it if it ended then) is scored on the
test split. That scoring is not counted in the clock. The run has *reached its accuracy*
once that pick's test return MSE and reward MSE are both at or below the paper's CSC means
(the ✓ of docs/paper/results.md). Issue 20's targets: at most 120 s on Timer, Moving and
Charger, 600 s on Lunar Lander. The time to early stop (what a user waits with the recipe
as it is) is beside it. ``--start j`` trains only the recipe's start j, alone (one member,
its seed as in the run; Moving's recipe has two starts), kept as ``<task>-s<seed>-start<j>.json``.
``--batch-size B --lr LR`` train with another batch size and learning rate than the recipe's
(to compare a recipe against another in the same session), kept with ``-b<B>-lr<LR>`` added.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from benchmarks.report import machine_line, markdown_table, write_section
from experiments.paper_figures import PAPER_MSE
from experiments.results_table import REWARD_UNIT
from spectator.models import build_model
from spectator.tasks.registry import get_task
from spectator.training.datasets import split_indices
from spectator.training.member_training import MemberEpoch, train_members
from spectator.training.metrics import evaluate_bags
from spectator.training.recipes import recipe_for
from spectator.training.runs import RESTART_SEED_STRIDE, _model_config, dataset_bags

SAVED = Path("runs/benchmarks/time_to_accuracy")
TARGET_S = {"lunar_lander": 600.0}  # issue 20's targets; 120 s on a 2D task
DEFAULT_TARGET_S = 120.0


@dataclass
class Outcome:
    task: str
    seed: int
    reached_s: float | None  # training seconds until the pick met both bars (None: never)
    reached_epoch: int | None
    total_s: float
    epochs: int  # over all starts
    final_return_mse: float
    final_reward_mse: float
    bars: tuple[float, float]
    measured: str = ""  # machine_line() of the run: CPU, revision, load when it started
    #: When ``measured``'s time and revision were read: "start" (since this field was added)
    #: or "end" (the first outcomes kept: read when the run ended; their load at its start).
    stamped: str = "end"
    #: ``None``: the recipe's starts together, as ``spectator train`` runs them; j: the
    #: recipe's start j trained alone (one member: ``--start j``).
    start: int | None = None
    #: The start whose pick first met both bars (None: never, or not recorded).
    reached_by: int | None = None
    #: The batch size and learning rate it trained with (None: not recorded, in the runs
    #: kept before they were; those trained with their task's recipe of the day).
    batch_size: int | None = None
    lr: float | None = None
    #: Whether they are not the task's recipe as it now is: ``--batch-size``/``--lr``
    #: overrides, or a run kept from an earlier recipe (Moving's batch 32, lr 0.003 runs).
    overridden: bool = False


def run(
    task: str,
    seed: int,
    start: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
) -> Outcome:
    """One run of ``task`` with ``seed`` (see the module docstring); with ``start``, only that
    start of the recipe's, trained alone (its seed as in the run); ``batch_size`` and ``lr``
    replace the recipe's where given."""
    bags, _ = dataset_bags(Path(f"data/{task}.npz"))
    train_idx, val_idx, test_idx = split_indices(len(bags), seed=0)
    train, val, test = (bags.subset(i) for i in (train_idx, val_idx, test_idx))
    config = _model_config("csc", get_task(task), train)
    recipe = replace(recipe_for(task, "csc", batch_size=batch_size, lr=lr), threads=1)
    default = recipe_for(task, "csc")
    overridden = (recipe.batch_size, recipe.lr) != (default.batch_size, default.lr)
    every = range(max(recipe.restarts, 1))
    if start is not None and start not in every:
        raise ValueError(f"{task}'s recipe has {len(every)} start(s); no start {start}")
    indices = list(every) if start is None else [start]
    starts = len(indices)
    models, configs = [], []
    for j in indices:
        start_seed = seed + j * RESTART_SEED_STRIDE
        torch.manual_seed(start_seed)
        models.append(build_model(config))
        configs.append(replace(recipe, seed=start_seed))
    paper = PAPER_MSE[task]["csc"]
    # Lunar Lander's paper reward MSE is quoted in units of 1e-5 (docs/paper/results.md).
    bars = (paper["return"][0], paper["reward"][0] / REWARD_UNIT.get(task, 1.0))
    best_val = [math.inf] * starts
    scored: list[tuple[float, float] | None] = [None] * starts  # test MSEs of each best
    excluded = 0.0
    reached: list[tuple[float, int, int]] = []
    clock = time.perf_counter()

    def on_epoch(event: MemberEpoch) -> None:
        nonlocal excluded
        k, log, result = event.member, event.log, event.result
        if result.best_epoch != log.epoch:
            return
        t0 = time.perf_counter()
        best_val[k] = result.criterion
        metrics = evaluate_bags(models[k], test)
        assert metrics.reward_mse is not None
        scored[k] = (metrics.return_mse, metrics.reward_mse)
        pick = min(range(starts), key=lambda j: best_val[j])
        figures = scored[pick]
        excluded += time.perf_counter() - t0
        if not reached and figures is not None and figures[0] <= bars[0] and figures[1] <= bars[1]:
            reached.append((time.perf_counter() - clock - excluded, log.epoch + 1, indices[pick]))

    results = train_members(models, [train] * starts, [val] * starts, configs, on_epoch=on_epoch)
    total = time.perf_counter() - clock - excluded
    pick = min(range(starts), key=lambda j: results[j].criterion)
    final = evaluate_bags(models[pick], test)
    assert final.reward_mse is not None
    return Outcome(
        task, seed, reached[0][0] if reached else None, reached[0][1] if reached else None,
        total, sum(r.epochs_run for r in results), final.return_mse, final.reward_mse, bars,
        start=start, reached_by=reached[0][2] if reached else None,
        batch_size=recipe.batch_size, lr=recipe.lr, overridden=overridden,
    )  # fmt: skip


def save(outcome: Outcome, folder: Path = SAVED) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    alone = "" if outcome.start is None else f"-start{outcome.start}"
    other = f"-b{outcome.batch_size}-lr{outcome.lr:g}" if outcome.overridden else ""
    path = folder / f"{outcome.task}-s{outcome.seed}{alone}{other}.json"
    path.write_text(json.dumps(asdict(outcome), indent=1) + "\n", encoding="utf-8")
    return path


def saved(folder: Path = SAVED) -> list[Outcome]:
    """Every outcome kept in ``folder``, in the order of :data:`ORDER` then seed."""
    out = []
    for path in folder.glob("*.json"):
        data = json.loads(path.read_text(encoding="utf-8"))
        data["bars"] = tuple(data["bars"])
        out.append(Outcome(**data))
    return sorted(
        out,
        key=lambda o: (
            ORDER.index(o.task) if o.task in ORDER else 99,
            o.seed,
            -1 if o.start is None else o.start,
            o.overridden,
        ),
    )


ORDER = ["timer", "moving", "charger", "key", "lunar_lander"]


def _starts(o: Outcome) -> str:
    """The starts column: how many trained together, or which one alone, and which reached."""
    if o.start is not None:
        return f"start {o.start} alone"
    n = max(recipe_for(o.task, "csc").restarts, 1)
    if n == 1:
        return "1"
    by = "" if o.reached_by is None else f" (start {o.reached_by} reached)"
    return f"{n} together{by}"


def _batch_lr(o: Outcome) -> tuple[int, float]:
    """The batch size and lr a run trained with: as recorded, else its task's recipe's (what
    such a run used)."""
    if o.batch_size is None or o.lr is None:
        recipe = recipe_for(o.task, "csc")
        return recipe.batch_size, recipe.lr
    return o.batch_size, o.lr


def _recipe(o: Outcome) -> str:
    """The batch / lr column."""
    batch, lr = _batch_lr(o)
    return f"{batch} / {lr:g}" + (" (not the recipe's)" if o.overridden else "")


def section(outcomes: list[Outcome]) -> str:
    rows = []
    for o in outcomes:
        target = TARGET_S.get(o.task, DEFAULT_TARGET_S)
        verdict = "met" if o.reached_s is not None and o.reached_s <= target else "missed"
        rows.append(
            [
                o.task,
                str(o.seed),
                _starts(o),
                _recipe(o),
                f"{o.bars[0]:g} / {o.bars[1]:g}",
                "never" if o.reached_s is None else f"{o.reached_s:.0f}",
                "–" if o.reached_epoch is None else str(o.reached_epoch),
                f"{o.total_s:.0f}",
                str(o.epochs),
                f"{o.total_s / max(o.epochs, 1):.2f}",
                f"{o.final_return_mse:.3g} / {o.final_reward_mse:.3g}",
                f"{target:.0f} {verdict}",
            ]
        )
    when = "\n".join(
        f"- {o.task}, seed {o.seed}{'' if o.start is None else f', start {o.start} alone'}"
        f"{f', batch {o.batch_size}, lr {o.lr:g}' if o.overridden else ''}: {o.measured}"
        + (" (Time and revision read when the run ended.)" if o.stamped == "end" else "")
        for o in outcomes
    )
    header = [
        "task", "seed", "starts", "batch / lr", "bars: return / reward MSE", "s to reach them",
        "epoch", "s to early stop", "epochs (all starts)", "s / epoch",
        "final test return / reward MSE", "target s",
    ]  # fmt: skip
    return (
        "## Time to accuracy, one CSC run (`python -m benchmarks.time_to_accuracy`)\n\n"
        "One run as `spectator train --task T --model csc --repeats 1` trains it (repeat 0's "
        "split, the recipe, one torch thread; Moving's two starts together, and, in the rows "
        "that say so, one of them trained alone: one member, `--start j`; or, where the batch "
        "/ lr column says so, another batch size and learning rate than the recipe's, "
        "`--batch-size B --lr LR`, measured beside it to compare). The clock stops "
        "while the run's current pick is scored on the test split (each time a start's "
        "validation figure improves); the run has reached its accuracy once that pick's test "
        "return and reward MSE are both at or below the paper's CSC means (docs/paper/"
        "results.md's ✓; Lunar Lander's on labels ÷100). Targets: at most 120 s on a 2D "
        "task, 600 s on Lunar Lander. This is a shared machine whose speed changes from day "
        "to day: rows measured on different days (the lines below the table) are not "
        "comparable in seconds.\n\n"
        + markdown_table(header, rows)
        + "\n"
        + "".join(f"{line}\n\n" for line in _alone_remarks(outcomes))
        + when
        + "\n"
    )


def _alone_remarks(outcomes: list[Outcome]) -> list[str]:
    """Where a start that reached the bars in the run with every start did otherwise alone."""
    lines = []
    for o in outcomes:
        if o.start is not None or o.reached_by is None:
            continue
        for a in outcomes:
            same = (a.task, a.seed, a.start, _batch_lr(a)) == (
                o.task, o.seed, o.reached_by, _batch_lr(o),
            )  # fmt: skip
            if same and a.reached_epoch != o.reached_epoch:
                alone = "never" if a.reached_s is None else f"at epoch {a.reached_epoch}"
                lines.append(
                    f"{o.task}, seed {o.seed}: start {o.reached_by} reached the bars at epoch "
                    f"{o.reached_epoch} in the run with every start, alone {alone} (final test "
                    f"reward MSE {a.final_reward_mse:.3g}). A start alone is the same member "
                    "to float rounding only: the stacked products of one and of several "
                    "members round differently, and over hundreds of epochs that is enough "
                    "for a start to end elsewhere."
                )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["timer", "moving", "charger"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument(
        "--start", type=int, help="train only this start of the recipe's, alone (one member)"
    )
    parser.add_argument(
        "--batch-size", type=int, help="train with this batch size, not the recipe's"
    )
    parser.add_argument("--lr", type=float, help="train with this learning rate, not the recipe's")
    parser.add_argument("--out", type=Path, help="write the section into this page")
    parser.add_argument("--report", action="store_true", help="train nothing: write the section")
    parser.add_argument("--saved", type=Path, default=SAVED, help="where outcomes are kept")
    args = parser.parse_args()
    if not args.report:
        for task in args.tasks:
            for seed in args.seeds:
                measured = machine_line(os.getloadavg())
                outcome = replace(
                    run(task, seed, args.start, args.batch_size, args.lr),
                    measured=measured,
                    stamped="start",
                )
                print(outcome, "→", save(outcome, args.saved), flush=True)
    text = section(saved(args.saved))
    print(text)
    if args.out is not None:
        write_section("time_to_accuracy", text, args.out)


if __name__ == "__main__":
    main()
