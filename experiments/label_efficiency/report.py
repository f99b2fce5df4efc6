"""The label-efficiency page: ``python -m experiments.label_efficiency report``.

Reads ``runs/label_efficiency/<task>/<kind>-<strategy>-s<seed>.json`` (and, where it exists,
the RL result ``runs/rl-label-efficiency``) and writes docs/guide/label-efficiency.md with one
plot per label kind (``label-efficiency-<kind>.png``): the per-step fit against the number
of labels, random against queried, the median over seeds with each seed's points.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

from experiments.doc_sections import write_section
from experiments.label_efficiency.recheck import FAR, RANKINGS, TOP
from experiments.label_efficiency.study import (
    BUDGETS,
    KINDS,
    MEMBERS,
    STRATEGIES,
    TASKS,
    VAL_EVERY,
)
from experiments.label_efficiency.where import KINDS_OF_STEP
from spectator.training.recipes import label_batch_size, recipe_for

__all__ = ["load_runs", "return_target", "target_lines", "write_report"]

RETURN_TARGET_BUDGET = 2000
RETURN_TARGET_QUERIED = 400
PREFERENCE_TARGET = 0.95
PREFERENCE_TARGET_PAIRS = 2000
RL_DIR = Path("runs/rl-label-efficiency")


def _load_if(runs: Path) -> dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]:
    """:func:`load_runs` of ``runs``, or nothing where that folder does not exist."""
    return load_runs(runs) if runs.is_dir() else {}


def load_runs(runs: Path) -> dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]:
    """``{(task, kind, strategy): {labels: [the seeds' rows]}}``."""
    out: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]] = {}
    for path in sorted(runs.glob("*/*-s*.json")):
        record = json.loads(path.read_text())
        key = (record["task"], record["kind"], record["strategy"])
        for row in record["rounds"]:
            out.setdefault(key, {}).setdefault(row["labels"], []).append(
                {**row, "seed": record["seed"]}
            )
    return out


def _median(rows: list[dict[str, Any]], field: str) -> float | None:
    values = [r[field] for r in rows if r.get(field) is not None and math.isfinite(r[field])]
    return statistics.median(values) if values else None


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}g}"


def return_target(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    task: str,
    field: str,
    strategy: str = "queried",
) -> tuple[float | None, int | None, float | None]:
    """Random's median ``field`` at 2,000 return labels, ``strategy``'s at 400 (``queried``:
    strategy=disagreement; ``hedged``: the variants' rule ``half``), and the fewest
    queried labels whose fit is as good as random's at 2,000 on both figures (median reward
    MSE no higher and median per-step Pearson no lower: a model that predicts the mean can
    match a stalled model's MSE without learning anything)."""
    random = data.get((task, "return", "random"), {})
    queried = data.get((task, "return", strategy), {})
    ref = _median(random.get(RETURN_TARGET_BUDGET, []), field)
    at_400 = _median(queried.get(RETURN_TARGET_QUERIED, []), field)
    if ref is None:
        return None, None, at_400
    reach = None
    ref_mse = _median(random.get(RETURN_TARGET_BUDGET, []), "reward_mse")
    ref_r = _median(random.get(RETURN_TARGET_BUDGET, []), "reward_pearson")
    for n in sorted(queried):
        mse = _median(queried[n], "reward_mse")
        r = _median(queried[n], "reward_pearson")
        known = mse is not None and r is not None and ref_mse is not None and ref_r is not None
        if known and mse <= ref_mse and r >= ref_r:  # type: ignore[operator]
            reach = n
            break
    return ref, reach, at_400


def _plot(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]], kind: str, path: Path
) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fields = ["reward_pearson", "reward_mse"] if kind == "return" else ["reward_pearson"]
    tasks = [t for t in TASKS if any((t, kind, s) in data for s in STRATEGIES)]
    if not tasks:
        return False
    fig, axes = plt.subplots(
        len(fields), len(tasks), figsize=(3.6 * len(tasks), 2.9 * len(fields)), squeeze=False
    )
    colours = {"random": "tab:grey", "queried": "tab:blue"}
    for col, task in enumerate(tasks):
        for row, field in enumerate(fields):
            ax = axes[row][col]
            for strategy in STRATEGIES:
                runs = data.get((task, kind, strategy), {})
                ns = sorted(runs)
                if not ns:
                    continue
                med = [_median(runs[n], field) for n in ns]
                ax.plot(ns, med, "-o", ms=3, color=colours[strategy], label=strategy)
                for n in ns:
                    ys = [r[field] for r in runs[n] if r.get(field) is not None]
                    ax.scatter([n] * len(ys), ys, s=8, alpha=0.4, color=colours[strategy])
            ax.set_xscale("log")
            if field == "reward_mse":
                ax.set_yscale("log")
            ax.set_title(task if row == 0 else "", fontsize=10)
            ax.set_xlabel(f"{kind} labels" if row == len(fields) - 1 else "")
            ax.set_ylabel(
                "per-step Pearson" if field == "reward_pearson" else "per-step reward MSE"
            )
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


#: The agents beside the study's: (label, summary folder, what its reward model learnt from).
RL_BASELINES = (
    ("oracle reward and hidden state", Path("runs/rl/key/oracle"), "–"),
    ("shipped CSC, h (http)", Path("runs/rl/key/csc-http"), "4,500 return labels"),
    (
        "shipped 5-member ensemble, every member's h",
        Path("runs/rl-ensemble/key/csc-local"),
        "4,500 return labels",
    ),
)


def _rl_row(label: str, paths: list[Path], labels: str) -> str:
    finals = [json.loads(p.read_text())["final_oracle_return"] for p in paths]
    sem = statistics.stdev(finals) / len(finals) ** 0.5 if len(finals) > 1 else 0.0
    return f"| {label} | {labels} | {len(finals)} | {statistics.fmean(finals):.1f} ± {sem:.1f} |"


def _rl_section() -> str:
    paths = sorted(RL_DIR.glob("*/key/*/s*/summary.json"))
    if not paths:
        return ""
    groups: dict[str, list[Path]] = {}
    for p in paths:
        groups.setdefault(p.relative_to(RL_DIR).parts[0], []).append(p)
    rows = [
        _rl_row("this study's 3-member ensemble", runs,
                f"{name.split('-')[-1]} {name.split('-')[0]} return labels")
        for name, runs in sorted(groups.items())
    ]  # fmt: skip
    rows += [
        _rl_row(label, sorted(folder.glob("s*/summary.json")), labels)
        for label, folder, labels in RL_BASELINES
        if any(folder.glob("s*/summary.json"))
    ]
    return (
        "\n## An agent on a reward model from few labels\n\n"
        "DoubleDQN on Key (the RL study's settings, docs/paper/rl.md; 40,000 env steps) on "
        "the reward and hidden state of the ensemble this study trained from 400 queried "
        "return labels (seed 0), in-process (`experiments/scripts/label_efficiency_rl.sh`), "
        "beside the RL study's agents; final oracle return over each run's last 50 episodes, "
        "mean ± SEM over seeds:\n\n"
        "| agent's reward | learnt from | seeds | final oracle return |\n|---|---|---|---|\n"
        + "\n".join(rows)
        + "\n"
    )


def _compare(
    runs_q: dict[int, list[dict[str, Any]]], runs_r: dict[int, list[dict[str, Any]]]
) -> str:
    """'ahead at 3 of 4 budgets (100: 0.30 against 0.20, …)' by median per-step Pearson, over
    the budgets both ran after the first (whose labels the two share)."""
    shared = sorted(set(runs_q) & set(runs_r))[1:]
    ahead = [
        n
        for n in shared
        if (_median(runs_q[n], "reward_pearson") or -1)
        > (_median(runs_r[n], "reward_pearson") or -1)
    ]
    pairs = ", ".join(
        f"{n:,}: {_fmt(_median(runs_q[n], 'reward_pearson'), 2)} against "
        f"{_fmt(_median(runs_r[n], 'reward_pearson'), 2)}"
        for n in shared
    )
    return f"ahead at {len(ahead)} of {len(shared)} budgets ({pairs})"


#: Below this per-step Pearson a run has learnt next to nothing (the predict-the-mean plateau).
STALLED = 0.3


def reading_lines(data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]) -> list[str]:
    """The page's reading of its figures, each number computed here."""
    lines = ["## Reading", ""]
    for task in TASKS:
        q, r = data.get((task, "return", "queried"), {}), data.get((task, "return", "random"), {})
        if q and r:
            lines.append(
                f"- **{task}, return labels**: queried labels, by median per-step Pearson, "
                f"{_compare(q, r)}."
            )
    timer = [
        row
        for strategy in STRATEGIES
        for n, rows in data.get(("timer", "return", strategy), {}).items()
        if n >= 1000
        for row in rows
    ]
    if timer:
        stalled = sum((row["reward_pearson"] or 0.0) < STALLED for row in timer)
        lines.append(
            f"- **Timer's figures measure training more than labels**: {stalled} of "
            f"{len(timer)} Timer runs at 1,000 labels or more ended with a per-step Pearson "
            f"under {STALLED} (their ensembles predicting about the mean: the plateau Timer's "
            "CSC recipe escapes only on some seeds, training/recipes.py), random and queried "
            "alike, and a run that fitted at one budget can stall at the next. Which labels "
            "were asked decides less there than whether the members escaped; its verdict in "
            "the target table is not evidence for or against the queries."
        )
    for task in ("key", "charger"):
        q = data.get((task, "preference", "queried"), {})
        r = data.get((task, "preference", "random"), {})
        if q and r:
            lines.append(
                f"- **{task}, preferences**: queried pairs, by median per-step Pearson, "
                f"{_compare(q, r)}."
            )
    q, r = data.get(("key", "rating", "queried"), {}), data.get(("key", "rating", "random"), {})
    if q and r:
        lines.append(f"- **key, ratings**: queried ratings {_compare(q, r)}.")
    cells = [
        [row["reward_pearson"] for row in rows] for runs in data.values() for rows in runs.values()
    ]
    pearsons = [p for p in cells if None not in p]
    gaps = [max(p) - min(p) for p in pearsons if len(p) > 1]
    if gaps:
        single = sum(len(p) == 1 for p in pearsons)
        lines.append(
            f"- **Seeds**: where two or more seeds ran the same task, kind, strategy and "
            f"budget ({len(gaps)} cases, {sum(len(p) > 2 for p in pearsons)} of them with "
            "three or more), their per-step Pearson spread (largest minus smallest) by a "
            f"median of {statistics.median(gaps):.2f} (largest {max(gaps):.2f}); {single} of "
            f"the {len(pearsons)} cells have one seed. A gap between the strategies smaller "
            "than that is not a finding."
        )
    lines.append("")
    return lines


def _has(data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]], strategy: str) -> bool:
    return any(kind == "return" and s == strategy for _, kind, s in data)


def with_hedged(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]], variants: Path
) -> dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]:
    """``data`` with the variants' rule ``half`` (``GET /v1/queries?strategy=hedged``) as the
    strategy ``hedged`` of return labels."""
    half = _load_if(variants / "half")
    extra = {(t, k, "hedged"): runs for (t, k, s), runs in half.items() if s == "queried"}
    return {**data, **extra}


def target_lines(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    tasks: tuple[str, ...] = TASKS,
) -> list[str]:
    """The two target tables (return labels: queried, by disagreement and, where it ran,
    hedged, against random; preferences alone) with their verdicts, as markdown lines (the
    page's and the README's); ``tasks``: the tasks the return-label table covers."""
    lines = [
        "Return labels: queried labels should reach the fit random labels reach at 2,000 "
        "with at most 400 (5× fewer), on two of the three tasks; queried by `GET /v1/queries`' "
        "default strategy (disagreement) and, where it ran, by strategy=hedged (the rule `half` "
        "of experiments/label_efficiency/variants.py). Medians over the seeds run (n: "
        "random's at 2,000, queried's at 400):",
        "",
        "| task | queried by | figure | random at 2,000 | queried at 400 | "
        "fewest queried labels as good | n | target |",
        "|---|---|---|---|---|---|---|---|",
    ]
    met: dict[str, set[str]] = {}
    strategies = ["queried"] + (["hedged"] if _has(data, "hedged") else [])
    for task in tasks:
        for strategy in strategies:
            if strategy != "queried" and (task, "return", strategy) not in data:
                continue
            by = "disagreement" if strategy == "queried" else strategy
            seeds = (
                f"{len(data.get((task, 'return', 'random'), {}).get(RETURN_TARGET_BUDGET, []))}, "
                f"{len(data.get((task, 'return', strategy), {}).get(RETURN_TARGET_QUERIED, []))}"
            )
            for field, name in (("reward_mse", "reward MSE"), ("reward_pearson", "Pearson")):
                ref, reach, at_400 = return_target(data, task, field, strategy)
                if ref is None:
                    lines.append(
                        f"| {task} | {by} | {name} | – | {_fmt(at_400)} | – | {seeds} | not run |"
                    )
                    continue
                ok = reach is not None and reach <= RETURN_TARGET_QUERIED
                if ok and field == "reward_mse":
                    met.setdefault(by, set()).add(task)
                shown = "not reached" if reach is None else f"{reach:,}"
                lines.append(
                    f"| {task} | {by} | {name} | {_fmt(ref)} | {_fmt(at_400)} | {shown} | "
                    f"{seeds} | {'met' if ok else 'missed'} |"
                )
    lines.append("")
    for strategy in strategies:
        by = "disagreement" if strategy == "queried" else strategy
        reached = met.get(by, set())
        lines.append(
            f"With strategy={by}, within 400 queried labels a fit as good as random's at 2,000 "
            f"on both figures on {len(reached)} of {len(tasks)} tasks"
            + (f" ({', '.join(sorted(reached))})" if reached else "")
            + f": {'met' if len(reached) >= 2 else 'missed'}."
        )
        lines.append("")
    lines += [
        f"Preferences alone: a per-step correlation of at least {PREFERENCE_TARGET} within "
        "2,000 pairs on Key and Charger (the best median over the budgets up to 2,000):",
        "",
        "| task | strategy | best median Pearson | at pairs | n | target |",
        "|---|---|---|---|---|---|",
    ]
    for task in ("key", "charger"):
        for strategy in STRATEGIES:
            runs_ = data.get((task, "preference", strategy), {})
            best = max(
                (
                    (_median(rows, "reward_pearson") or -1.0, n, len(rows))
                    for n, rows in runs_.items()
                    if n <= PREFERENCE_TARGET_PAIRS
                ),
                default=None,
            )
            if best is None:
                lines.append(f"| {task} | {strategy} | – | – | 0 | not run |")
                continue
            ok = best[0] >= PREFERENCE_TARGET
            lines.append(
                f"| {task} | {strategy} | {best[0]:.3f} | {best[1]:,} | {best[2]} | "
                f"{'met' if ok else 'missed'} |"
            )
    return lines


#: What each rule of experiments/label_efficiency/variants.py does, as the page says it.
RULE_WORDS = {
    "base": "the served rule (`GET /v1/queries`)",
    "random": "random labels",
    "half": "`strategy=hedged`: half by the served rule, half at random",
    "mix": "the served score, diversity also over the episode's own observations",
    "cover": "no model: diversity over the episode's own observations alone",
}


def _curve(cells: dict[int, list[dict[str, Any]]], field: str) -> str:
    return " → ".join(_fmt(_median(cells[n], field), 2) for n in sorted(cells))


def variant_lines(
    variants: Path, study: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]
) -> list[str]:
    """The section on the other rules tried for return labels
    (``runs/label_efficiency_variants/<rule>/``), or nothing where none ran; ``study`` (the
    study's records) gives each task's bar, random labels at 2,000."""
    runs = {rule: load_runs(variants / rule) for rule in RULE_WORDS if (variants / rule).is_dir()}
    rows: list[str] = []
    bars: list[str] = []
    for task in TASKS:
        best: tuple[float, str, float | None] | None = None
        for rule, data in runs.items():
            strategy = "random" if rule == "random" else "queried"
            cells = data.get((task, "return", strategy), {})
            if not cells:
                continue
            last = max(cells)
            seeds = ", ".join(
                f"{r['reward_pearson']:.3f}" for r in sorted(cells[last], key=lambda r: r["seed"])
            )
            curve = _curve(cells, "reward_pearson")
            r, mse = _median(cells[last], "reward_pearson"), _median(cells[last], "reward_mse")
            rows.append(
                f"| {task} | {rule}: {RULE_WORDS[rule]} | {len(cells[last])} | {curve} | "
                f"{last:,} | {seeds} | {_fmt(r)} | {_fmt(mse)} |"
            )
            if rule != "random" and r is not None and (best is None or r > best[0]):
                best = (r, f"{rule} at {last:,}", mse)
        again = runs.get("base", {}).get((task, "return", "queried"), {})
        before = study.get((task, "return", "queried"), {})
        shared = sorted(set(again) & set(before))
        if shared:
            n = shared[-1]
            by_seed = {r["seed"]: r for r in before[n]}
            pairs = [
                f"seed {r['seed']}: {r['reward_pearson']:.3f} against "
                f"{by_seed[r['seed']]['reward_pearson']:.3f}"
                for r in sorted(again[n], key=lambda r: r["seed"])
                if r["seed"] in by_seed
            ]
            if pairs:
                bars.append(
                    f"- **{task}, the served rule run twice**: at {n:,} labels, rerun here "
                    f"against the study's own run of the same seed ({'; '.join(pairs)}). The "
                    "code is the same rule; the training arithmetic is not bit for bit the "
                    "same (the study's runs predate the compiled recurrence, "
                    "models/lstm_kernel.py), which changes the members, hence the labels "
                    "they ask for next."
                )
        bar = study.get((task, "return", "random"), {}).get(RETURN_TARGET_BUDGET, [])
        if best is not None and bar:
            bars.append(
                f"- **{task}**: the best rule here, {best[1]} labels, median Pearson "
                f"{best[0]:.3f} (reward MSE {_fmt(best[2])}), against the target's bar, the "
                f"study's random labels at {RETURN_TARGET_BUDGET:,}: "
                f"{_fmt(_median(bar, 'reward_pearson'))} ({_fmt(_median(bar, 'reward_mse'))})."
            )
    if not rows:
        return []
    command = "python -m experiments.label_efficiency variant --rule R --task T --seed S"
    return [
        "## Other rules tried for return labels",
        "",
        "Whether another way of picking return labels closes the gap: each rule replaces "
        "only how the queried strategy picks the next budget's episodes "
        "(`experiments/label_efficiency/variants.py`; the same first labels, labellers, "
        "ensembles and scores), rerun beside the served rule and random labels with the "
        f"same code (`{command}`; records in runs/label_efficiency_variants/). Median "
        "per-step Pearson at each budget, then each seed's at the last:",
        "",
        "| task | rule | n | median Pearson by budget | last budget | each seed's Pearson | "
        "median Pearson | median reward MSE |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *bars,
        *([""] if bars else []),
    ]


#: Where the runs with the members' LSTMs started from forget-gate bias 2 are, beside the
#: study's records (experiments/scripts/label_efficiency_forget_bias.sh).
FORGET_BIAS_RUNS = "label_efficiency_forget_bias2"


def forget_bias_lines(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    study: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """The section on the study's runs again with forget-gate bias 2 (``data``: their records,
    :func:`load_runs`), beside the study's own (``study``), with the targets read off them;
    nothing where none ran."""
    if not data:
        return []
    rows = []
    ahead, compared = 0, 0
    for task in TASKS:
        for kind in KINDS:
            for strategy in STRATEGIES:
                cells = data.get((task, kind, strategy), {})
                if not cells:
                    continue
                before = study.get((task, kind, strategy), {})
                shared = {n: before[n] for n in cells if n in before}
                for n, rows_before in shared.items():
                    a, b = (
                        _median(cells[n], "reward_pearson"),
                        _median(rows_before, "reward_pearson"),
                    )
                    if a is not None and b is not None:
                        compared += 1
                        ahead += a > b
                last = max(cells)
                seeds = ", ".join(
                    f"{r['reward_pearson']:.3f}"
                    for r in sorted(cells[last], key=lambda r: r["seed"])
                )
                old = _median(before.get(last, []), "reward_pearson")
                new = _median(cells[last], "reward_pearson")
                rows.append(
                    f"| {task} | {kind} | {strategy} | {_curve(shared, 'reward_pearson')} | "
                    f"{_curve(cells, 'reward_pearson')} | {last:,} | "
                    f"{len(before.get(last, []))}, {len(cells[last])} | {_fmt(old)} | "
                    f"{_fmt(new)} ({seeds}) |"
                )
    tasks = tuple(t for t in TASKS if any(k[0] == t for k in data))
    command = (
        "python -m experiments.label_efficiency run --task T --kind K --strategy S --seed N "
        f"--forget-bias 2 --out runs/{FORGET_BIAS_RUNS}"
    )
    return [
        "## Forget-gate bias 2",
        "",
        "The same runs (the same labellers, seeds, budgets, query rule and scores) with each "
        "member's LSTM started from a forget-gate bias of 2 instead of the models' 1: at the "
        "start of training the cell keeps σ(2) = 0.88 of its memory a step instead of "
        "σ(1) = 0.73. Why it was tried: within one ensemble, members trained on the same "
        "labels ended far apart in per-step fit, as if some had not learnt to carry the "
        "hidden quantity (Charger's charge, banked over up to 50 steps and paid out later) "
        "across the episode; a cell that forgets less at the start is the usual remedy. "
        f"`{command}` (the list: `experiments/scripts/label_efficiency_forget_bias.sh`; "
        f"records in runs/{FORGET_BIAS_RUNS}/); `spectator train --forget-bias 2` trains a "
        "served model so. The tasks' recipes keep bias 1: the paper-reproduction runs, "
        "shipped models and timings were measured with it.",
        "",
        "Median per-step Pearson by budget, with bias 1 (the study above) and bias 2, then at "
        "the last budget (n: seeds, bias 1 and 2):",
        "",
        "| task | kind | strategy | bias 1 by budget | bias 2 by budget | last budget | n | "
        "bias 1 | bias 2 (each seed) |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Bias 2 ahead of bias 1, by median per-step Pearson, in {ahead} of the {compared} "
        "cells (task, kind, strategy, budget) both ran.",
        "",
        "The targets read off the bias-2 runs (return labels: their own random labels at "
        "2,000 are the bar):",
        "",
        *target_lines(data, tasks),
        "",
    ]


def forget_bias_summary(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """One line for the README: the preference target's cells and the return-label bar and
    400-label figures of the runs at forget-gate bias 2 (``data``: their records), or nothing
    where none ran."""
    parts = []
    for task in TASKS:
        pref = data.get((task, "preference", "queried"), {}).get(2000, [])
        if pref:
            parts.append(
                f"{task} queried pairs at 2,000 {_fmt(_median(pref, 'reward_pearson'))} "
                f"(n {len(pref)})"
            )
    for task in TASKS:
        bar = data.get((task, "return", "random"), {}).get(RETURN_TARGET_BUDGET, [])
        at_400 = data.get((task, "return", "queried"), {}).get(RETURN_TARGET_QUERIED, [])
        if bar and at_400:
            parts.append(
                f"{task} return labels, queried at 400 {_fmt(_median(at_400, 'reward_pearson'))}"
                f" against random at 2,000 {_fmt(_median(bar, 'reward_pearson'))} "
                f"(n {len(at_400)}, {len(bar)})"
            )
    if not parts:
        return []
    return [
        "",
        "With each member's LSTM started from forget-gate bias 2 instead of 1 (the study's "
        "runs again, `experiments/scripts/label_efficiency_forget_bias.sh`; the page's "
        "section *Forget-gate bias 2*), median per-step Pearson: " + "; ".join(parts) + ".",
    ]


#: Where the runs with spare members picked by agreement are
#: (experiments/scripts/label_efficiency_agreement.sh).
AGREEMENT_RUNS = "label_efficiency_agreement"


def _seeds(rows: list[dict[str, Any]]) -> str:
    return ", ".join(f"{r['reward_pearson']:.3f}" for r in sorted(rows, key=lambda r: r["seed"]))


def agreement_lines(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    bias2: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """The section on the runs with spare members (``data``: their records, queried runs),
    beside the same runs at forget-gate bias 2 without (``bias2``), with the targets read off
    them (random labels: ``bias2``'s); nothing where none ran."""
    if not data:
        return []
    rows, seconds = [], []
    swapped, budgets = 0, 0
    scored: list[tuple[list[int], list[float]]] = []  # (kept, each member's test Pearson)
    for task in TASKS:
        for kind in ("preference", "return"):
            cells = data.get((task, kind, "queried"), {})
            if not cells:
                continue
            before = bias2.get((task, kind, "queried"), {})
            for rows_n in cells.values():
                for r in rows_n:
                    budgets += 1
                    swapped += r.get("kept", list(range(MEMBERS))) != list(range(MEMBERS))
                    member = r.get("member_pearson")
                    if member and "kept" in r and None not in member:
                        scored.append((r["kept"], member))
            last = max(cells)
            old, new = before.get(last, []), cells[last]
            seconds.append(f"{task} {kind} {_fmt(_median(new, 'seconds'), 3)} s")
            shared = {n: before[n] for n in cells if n in before}
            rows.append(
                f"| {task} | {kind} | {_curve(shared, 'reward_pearson')} "
                f"| {_curve(cells, 'reward_pearson')} | {last:,} | {len(old)}, {len(new)} | "
                f"{_fmt(_median(old, 'reward_pearson'))} ({_seeds(old) or '–'}) | "
                f"{_fmt(_median(new, 'reward_pearson'))} ({_seeds(new)}) |"
            )
    checked = []
    if scored:
        best = sum(
            set(kept) == set(sorted(range(len(m)), key=lambda k: -m[k])[:MEMBERS])
            for kept, m in scored
        )
        kept_mean = statistics.mean(m[k] for kept, m in scored for k in kept)
        rest = [m[k] for kept, m in scored for k in range(len(m)) if k not in kept]
        checked = [
            f"Where each member's own test fit was recorded ({len(scored)} ensembles, runs "
            f"started after it was added), the kept {MEMBERS} were the best {MEMBERS} by "
            f"per-step Pearson in {best}; the kept members' mean Pearson {_fmt(kept_mean)}, "
            f"the others' {_fmt(statistics.mean(rest) if rest else None)}.",
            "",
        ]
    merged = {**bias2, **data}
    tasks = tuple(t for t in TASKS if (t, "return", "queried") in data)
    targets = target_lines(merged, tasks)
    if not tasks:  # no return-label run here: the preference table alone
        targets = targets[next(i for i, x in enumerate(targets) if x.startswith("Preferences")) :]
    command = (
        "python -m experiments.label_efficiency run --task T --kind K --strategy queried "
        f"--seed N --forget-bias 2 --spare 3 --out runs/{AGREEMENT_RUNS}"
    )
    return [
        "## Members picked by agreement",
        "",
        f"The queried runs again at forget-gate bias 2, with {MEMBERS} spare members at each "
        f"budget: {2 * MEMBERS} members train together on the labels and the {MEMBERS} that "
        "agree most among themselves on 1,000 of the pool's episodes are the ensemble "
        "(agreement: the linear correlation of two members' per-step rewards; the most "
        "agreeing pair, then one at a time the member agreeing best with those chosen: "
        "`training/ensembles.py`'s `most_agreeing`). No labels are read to choose. Why: "
        "members trained on the same labels end far apart in per-step fit (the section "
        "above), as if some had not learnt to carry the hidden quantity, and their "
        "validation loss need not tell them apart; members that fit the truth agree with "
        "each other, and each poor one disagrees in its own way. The queries of the next "
        "budget come from the kept members. "
        f"`{command}` (the list: `experiments/scripts/label_efficiency_agreement.sh`; records "
        f"in runs/{AGREEMENT_RUNS}/, each budget's agreement matrix and kept members in them); "
        "`spectator models ensemble --best N --by agreement --episodes SOURCE` picks a served "
        "ensemble's runs so.",
        "",
        "Median per-step Pearson by budget, at bias 2 without spare members (the section "
        "above) and with them picked by agreement, then at the last budget (n: seeds, "
        "without and with):",
        "",
        "| task | kind | bias 2 by budget | picked by agreement by budget | last budget | n | "
        "bias 2 (each seed) | picked by agreement (each seed) |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"The kept members were other than the first {MEMBERS} trained in {swapped} of the "
        f"{budgets} (run, budget) ensembles. The cost: twice the members trained together "
        "(the last budget's training, median: " + ", ".join(seconds) + "; one thread, and "
        "not the machine the runs without spare members ran on).",
        "",
        *checked,
        "The targets read off these runs (random labels, and the kinds not rerun here: the "
        "bias-2 runs'):",
        "",
        *targets,
        "",
    ]


def _target_cell(rows: list[dict[str, Any]], task: str, extra: str = "") -> str | None:
    """One task's preference-target cell of a README line (``extra`` after its seeds), or
    ``None`` where no run reached the target's pairs."""
    median = _median(rows, "reward_pearson")
    if median is None:
        return None
    verdict = "met" if median >= PREFERENCE_TARGET else "missed"
    return f"{task} {_fmt(median)} (n {len(rows)}; {_seeds(rows)}{extra}): {verdict}"


def _target_rows(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]], task: str
) -> list[dict[str, Any]]:
    return data.get((task, "preference", "queried"), {}).get(PREFERENCE_TARGET_PAIRS, [])


def agreement_summary(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """One README line: the preference target's cells of the runs with spare members picked
    by agreement (``data``: their records), or nothing where none ran."""
    parts = [c for t in TASKS if (c := _target_cell(_target_rows(data, t), t)) is not None]
    if not parts:
        return []
    return [
        "",
        f"With {MEMBERS} spare members at each budget and the {MEMBERS} that agree most on "
        "the pool kept (bias 2; `experiments/scripts/label_efficiency_agreement.sh`; the "
        "page's section *Members picked by agreement*), median per-step Pearson of the queried "
        f"pairs at {PREFERENCE_TARGET_PAIRS:,}: " + "; ".join(parts) + ".",
    ]


def _preference_targets(
    data: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """:func:`target_lines`' preference table alone, without the cells none of ``data`` ran."""
    lines = target_lines(data, ())
    lines = lines[next(i for i, x in enumerate(lines) if x.startswith("Preferences")) :]
    return [x for x in lines if not x.endswith("| 0 | not run |")]


#: Where the preference runs with batches capped at 16 pairs are, and their control: Charger's
#: queried runs again at the rule's batch, on the same machine
#: (experiments/scripts/label_efficiency_batch.sh).
BATCH_RUNS = "label_efficiency_batch16"
BATCH_CONTROL_RUNS = "label_efficiency_batch32"
BATCH_CAP = 16


def _repeats(
    capped: dict[int, list[dict[str, Any]]], control: dict[int, list[dict[str, Any]]], below: int
) -> tuple[int, int]:
    """(rows the same, rows compared): the budgets under ``below`` that both ran, by seed, the
    same when their per-step Pearson and reward MSE are."""
    same = total = 0
    for n, rows in control.items():
        if n >= below:
            continue
        by_seed = {r["seed"]: r for r in capped.get(n, [])}
        for r in rows:
            other = by_seed.get(r["seed"])
            if other is None:
                continue
            total += 1
            same += all(r.get(f) == other.get(f) for f in ("reward_pearson", "reward_mse"))
    return same, total


def batch_lines(
    capped: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    control: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    bias2: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """The section on the preference runs with batches capped at :data:`BATCH_CAP` pairs
    (``capped``), beside their control (``control``: the same runs at the rule's batch on the
    same machine) and the bias-2 runs (``bias2``), with the preference target read off the
    capped runs; nothing where none ran."""
    if not capped:
        return []
    rows, repeats = [], []
    for task in TASKS:
        for strategy in STRATEGIES:
            cells = capped.get((task, "preference", strategy), {})
            if not cells:
                continue
            last = max(cells)
            earlier = bias2.get((task, "preference", strategy), {}).get(last, [])
            again = control.get((task, "preference", strategy), {})
            batches = sorted({r["batch_size"] for r in cells[last] if "batch_size" in r})
            rule = sorted({r["batch_size"] for r in earlier + again.get(last, [])})
            rows.append(
                f"| {task} | {strategy} | {last:,} | {', '.join(map(str, rule)) or '–'} | "
                f"{', '.join(map(str, batches))} | "
                f"{_fmt(_median(earlier, 'reward_pearson'))} ({_seeds(earlier) or '–'}) | "
                f"{_fmt(_median(again.get(last, []), 'reward_pearson'))} "
                f"({_seeds(again.get(last, [])) or '–'}) | "
                f"{_fmt(_median(cells[last], 'reward_pearson'))} ({_seeds(cells[last])}) |"
            )
            if again:
                same, total = _repeats(cells, again, last)
                before = bias2.get((task, "preference", strategy), {})
                other, compared = _repeats(before, again, last)
                repeats.append(
                    f"{task} {strategy}: {same} of {total} (the bias-2 runs: {other} of {compared})"
                )
    targets = _preference_targets({**bias2, **capped})
    train = PREFERENCE_TARGET_PAIRS - PREFERENCE_TARGET_PAIRS // VAL_EVERY
    rule_batch = label_batch_size(train)
    below = label_batch_size(1000 - 1000 // VAL_EVERY)
    command = (
        "python -m experiments.label_efficiency run --task T --kind preference --strategy S "
        f"--seed N --forget-bias 2 --max-batch {BATCH_CAP} --out runs/{BATCH_RUNS}"
    )
    repeated = (
        [
            "Below the last budget the control ran the capped runs' settings, so on one "
            "machine it should repeat them exactly: (seed, budget) rows with the same "
            "per-step Pearson and reward MSE, " + "; ".join(repeats) + ". The bias-2 runs "
            "(the section above) ran the same settings on another machine: where their "
            "figures differ, float rounding that differs between CPUs was amplified by "
            "training, so the spread between those runs and the control is what a rerun "
            "elsewhere costs.",
            "",
        ]
        if repeats
        else []
    )
    return [
        f"## Preference batches of {BATCH_CAP}",
        "",
        "The preference runs again at forget-gate bias 2, with every budget's batch capped at "
        f"{BATCH_CAP} pairs. A user task's batch follows its training labels "
        "(`training/recipes.py`'s `label_batch_size`: the power of two nearest labels / 50, "
        f"8 to 128); at 2,000 pairs ({train:,} training pairs) that is {rule_batch}, "
        f"{-(-train // rule_batch)} steps an epoch, and at 1,000 it is {below}; "
        f"capped at {BATCH_CAP} the last budget takes {-(-train // BATCH_CAP)} steps an epoch "
        "and every smaller budget is unchanged. Why: a pair's loss is one Bradley–Terry term "
        "over two whole episodes, a weaker signal per label than a return, so more and "
        "noisier steps an epoch may help where the pairs are many. The control: Charger's "
        "queried runs once more at the rule's batch, on the "
        "machine the capped runs ran on, so that the last budget differs in its batch size "
        f"alone. `{command}` (the list and the control: "
        "`experiments/scripts/label_efficiency_batch.sh`; records in "
        f"runs/{BATCH_RUNS}/ and runs/{BATCH_CONTROL_RUNS}/).",
        "",
        "Per-step Pearson at the last budget: the bias-2 runs (the rule's batch, another "
        f"machine), the control (the rule's batch, this machine) and capped at {BATCH_CAP} "
        "(medians, each seed in brackets):",
        "",
        "| task | strategy | pairs | rule's batch | capped batch | bias 2 | control | "
        f"capped at {BATCH_CAP} |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *repeated,
        "The preference target read off the capped runs (where a cell did not run capped, "
        "the bias-2 runs'):",
        "",
        *targets,
        "",
    ]


def batch_summary(
    capped: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    control: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """One README line: the preference target's cells of the capped runs, beside the
    control's where it ran, or nothing where none ran."""
    parts = []
    for task in TASKS:
        base = _target_rows(control, task)
        against = (
            f"; the rule's batch on the same machine {_fmt(_median(base, 'reward_pearson'))} "
            f"({_seeds(base)})"
            if base
            else ""
        )
        cell = _target_cell(_target_rows(capped, task), task, against)
        if cell is not None:
            parts.append(cell)
    if not parts:
        return []
    return [
        "",
        f"With preference batches capped at {BATCH_CAP} pairs (bias 2; "
        "`experiments/scripts/label_efficiency_batch.sh`; the page's section *Preference "
        f"batches of {BATCH_CAP}*), median per-step Pearson of the queried pairs at "
        f"{PREFERENCE_TARGET_PAIRS:,}: " + "; ".join(parts) + ".",
    ]


#: Where the preference runs with five members a budget are
#: (experiments/scripts/label_efficiency_members.sh).
MEMBERS_RUNS = "label_efficiency_members5"


def members_lines(
    larger: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    control: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
    bias2: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """The section on the runs with larger ensembles (``larger``), beside the batch section's
    control (the same runs with :data:`MEMBERS` members on the same machine, where it ran) and
    the bias-2 runs, with the preference target read off them; nothing where none ran."""
    if not larger:
        return []
    rows, reached, seconds, sizes = [], [], [], set()
    keys = [k for task in TASKS for k in sorted(larger) if k[0] == task]
    for key in keys:
        cells = larger[key]
        task, kind, strategy = key
        sizes |= {len(r["best_epochs"]) for rows_n in cells.values() for r in rows_n}
        last = max(cells)
        seconds.append(f"{task} {_fmt(_median(cells[last], 'seconds'), 3)} s")
        counts = []
        for name, base in (("bias 2", bias2), ("control", control), ("more members", larger)):
            before = base.get(key, {})
            if not before:
                continue
            at_last = before.get(last, [])
            if at_last:
                n_ok = sum(r["reward_pearson"] >= PREFERENCE_TARGET for r in at_last)
                counts.append(f"{name} {n_ok} of {len(at_last)}")
            if base is larger:
                continue
            shared = {n: before[n] for n in cells if n in before}
            rows.append(
                f"| {task} | {kind} | {strategy} | {name} | {_curve(shared, 'reward_pearson')} | "
                f"{_curve(cells, 'reward_pearson')} | {last:,} | "
                f"{_fmt(_median(at_last, 'reward_pearson'))} ({_seeds(at_last) or '–'}) | "
                f"{_fmt(_median(cells[last], 'reward_pearson'))} ({_seeds(cells[last])}) |"
            )
        if kind == "preference" and last == PREFERENCE_TARGET_PAIRS:
            reached.append(f"{task}: " + ", ".join(counts))
    size = ", ".join(map(str, sorted(sizes)))
    tasks = " and ".join(dict.fromkeys(k[0].capitalize() for k in keys))
    targets = _preference_targets({**bias2, **larger})
    command = (
        "python -m experiments.label_efficiency run --task T --kind preference "
        f"--strategy queried --seed N --forget-bias 2 --members {size} "
        f"--out runs/{MEMBERS_RUNS}"
    )
    return [
        f"## Ensembles of {size} members",
        "",
        f"The queried preference runs of {tasks} again at forget-gate bias 2 with {size} "
        f"members a budget instead of {MEMBERS}, trained together as before, the rule's batch. "
        "Why: the members trained on the same pairs end in basins of different per-step fit "
        "(the sections above), and the served reward is their mean, so more members average "
        "more of that spread away; the ensembles `spectator models ensemble` ships, and the "
        "shipped ones, have five. The queries of the next budget come from the larger "
        f"ensemble too. `{command}` (`experiments/scripts/label_efficiency_members.sh`; "
        f"records in runs/{MEMBERS_RUNS}/).",
        "",
        f"Median per-step Pearson by budget, with {MEMBERS} members (the bias-2 runs, on "
        "another machine, and, for Charger, the batch section's control, on the machine these "
        f"ran on) and with {size}, then at the last budget (each seed in brackets):",
        "",
        f"| task | kind | strategy | {MEMBERS} members | {MEMBERS} by budget | {size} by budget | "
        f"last budget | {MEMBERS} members | {size} members |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *(
            [
                f"Seeds at or above {PREFERENCE_TARGET} at {PREFERENCE_TARGET_PAIRS:,} pairs "
                f"(more members: {size}): " + "; ".join(reached) + ".",
                "",
            ]
            if reached
            else []
        ),
        "The cost: the last budget's training, median: " + ", ".join(seconds) + " (one "
        "thread, the machine shared with other runs).",
        "",
        "The preference target read off these runs (where a cell did not run here, the "
        "bias-2 runs'):",
        "",
        *targets,
        "",
    ]


def members_summary(
    larger: dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]],
) -> list[str]:
    """One README line: the preference target's cells of the larger ensembles, or nothing."""
    parts = [c for t in TASKS if (c := _target_cell(_target_rows(larger, t), t)) is not None]
    sizes = {len(r["best_epochs"]) for t in TASKS for r in _target_rows(larger, t)}
    if not parts:
        return []
    size = ", ".join(map(str, sorted(sizes)))
    return [
        "",
        f"With {size} members a budget instead of {MEMBERS} (bias 2; "
        "`experiments/scripts/label_efficiency_members.sh`; the page's section *Ensembles of "
        f"{size} members*), median per-step Pearson of the queried pairs at "
        f"{PREFERENCE_TARGET_PAIRS:,}: " + "; ".join(parts) + ".",
    ]


#: The return-label runs with the Huber return loss, and their control: the same runs with the
#: squared error on the same machine (experiments/scripts/label_efficiency_huber.sh). Each
#: arm: its folder beside the study's, its column's name, what it changes.
HUBER = 0.5
HUBER_ARM = f"Huber {HUBER}"
LOSS_ARMS = (
    ("label_efficiency_squared", "squared error", "the squared error (the control)"),
    ("label_efficiency_huber", HUBER_ARM, f"the Huber loss at {HUBER}"),
    (
        "label_efficiency_huber_ep300",
        "Huber, 300 epochs",
        "the Huber loss and at most 300 epochs a budget (`--max-epochs 300`: the recipe's "
        "cosine decay stretched to match)",
    ),
    (
        "label_efficiency_huber_fine",
        "Huber, asked 50 at a time",
        "the Huber loss and the queries asked 50 at a time (budgets 50, 100, 150, …, 400: "
        "each new 50 picked by the model trained on the labels before them)",
    ),
)
Runs = dict[tuple[str, str, str], dict[int, list[dict[str, Any]]]]
#: The cells the section sets the arms beside each other at: (strategy, labels).
LOSS_CELLS = (
    ("queried", RETURN_TARGET_QUERIED),
    ("random", RETURN_TARGET_QUERIED),
    ("random", RETURN_TARGET_BUDGET),
)


def _arm(arms: list[tuple[str, str, Runs]], name: str) -> Runs:
    """The records of the arm called ``name`` (nothing where it did not run)."""
    return next((d for _, n, d in arms if n == name), {})


def _wins(above: list[dict[str, Any]], below: list[dict[str, Any]]) -> tuple[int, int]:
    """(seeds where ``above``'s per-step Pearson is the higher, seeds both ran)."""
    mine = {r["seed"]: r["reward_pearson"] for r in above}
    shared = [(mine[r["seed"]], r["reward_pearson"]) for r in below if r["seed"] in mine]
    return sum(a > b for a, b in shared), len(shared)


def _loss_cell(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "–"
    mse = _fmt(_median(rows, "reward_mse"))
    return f"{_fmt(_median(rows, 'reward_pearson'))} ({_seeds(rows)}); MSE {mse}"


Verdict = tuple[str, str, str, bool, str | None]


def _loss_verdicts(arms: list[tuple[str, str, Runs]], fallback: str = HUBER_ARM) -> list[Verdict]:
    """(arm, task, the table's row, met, words where met below 400 only) for each arm with
    queried runs at 400 and a bar: its own random labels at 2,000, else the ``fallback`` arm's
    (the Huber arm's by default). Met below 400 only: the fewest labels as good are under 400
    but the medians at 400 itself fall short of the bar."""
    huber = _arm(arms, fallback)
    out = []
    for _, name, data in arms:
        for task in TASKS:
            queried = data.get((task, "return", "queried"), {})
            if RETURN_TARGET_QUERIED not in queried:
                continue
            own = data.get((task, "return", "random"), {}).get(RETURN_TARGET_BUDGET)
            bar_of = "its own" if own else f"{fallback}'s"
            bar = own or huber.get((task, "return", "random"), {}).get(RETURN_TARGET_BUDGET)
            if not bar:
                continue
            both = {(task, "return", "random"): {RETURN_TARGET_BUDGET: bar}}
            both[(task, "return", "queried")] = queried
            ref, reach, at_400 = return_target(both, task, "reward_pearson")
            ref_mse, _, mse_400 = return_target(both, task, "reward_mse")
            met = reach is not None and reach <= RETURN_TARGET_QUERIED
            shown = "not reached" if reach is None else f"{reach:,}"
            known = None not in (ref, ref_mse, at_400, mse_400)
            short = known and (at_400 < ref or mse_400 > ref_mse)  # type: ignore[operator]
            below_only = (
                f"{name} on {task} (at {shown}; at 400 {_fmt(at_400)} / {_fmt(mse_400)} "
                f"against {_fmt(ref)} / {_fmt(ref_mse)})"
                if met and short
                else None
            )
            out.append(
                (
                    name,
                    task,
                    f"| {name} | {task} | {bar_of} | {_fmt(ref)} / {_fmt(ref_mse)} | "
                    f"{_fmt(at_400)} / {_fmt(mse_400)} | {shown} | {'met' if met else 'missed'} |",
                    met,
                    below_only,
                )
            )
    return out


def _seed_by_seed(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """For each arm after the control, at each of the target's cells both ran: in how many
    seeds its per-step Pearson was above that of the arm it adds to (the Huber arm's for the
    levers tried with the Huber loss, the control's for the Huber arm)."""
    if len(arms) < 2:
        return []
    out = []
    for _, name, data in arms[1:]:
        ref_name = arms[0][1] if name == HUBER_ARM else HUBER_ARM
        parts = _cell_wins(data, _arm(arms, ref_name))
        if parts:
            out.append(f"{name} above {ref_name}: " + ", ".join(parts))
    return out


def _cell_wins(data: Runs, ref: Runs) -> list[str]:
    """At each of :data:`LOSS_CELLS` both ran, over the tasks: in how many seeds ``data``'s
    per-step Pearson was above ``ref``'s, as words."""
    parts = []
    for strategy, n in LOSS_CELLS:
        counts = [
            _wins(data.get(key, {}).get(n, []), ref.get(key, {}).get(n, []))
            for key in ((task, "return", strategy) for task in TASKS)
        ]
        wins, total = sum(w for w, _ in counts), sum(t for _, t in counts)
        if total:
            parts.append(f"{strategy} at {n:,} in {wins} of {total}")
    return parts


def _cell_rows(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """The table rows of every task and :data:`LOSS_CELLS` cell some arm ran, one column an
    arm."""
    rows = []
    for task in TASKS:
        for strategy, n in LOSS_CELLS:
            cells = [d.get((task, "return", strategy), {}).get(n, []) for _, _, d in arms]
            if any(cells):
                rows.append(
                    f"| {task} | {strategy} | {n:,} | " + " | ".join(map(_loss_cell, cells)) + " |"
                )
    return rows


def _arm_table(names: list[str], rows: list[str]) -> list[str]:
    """The arms' table (:func:`_cell_rows`) with its caption and header."""
    return [
        "Per-step Pearson at the target's budgets, median (each seed), and median per-step "
        "reward MSE:",
        "",
        "| task | strategy | labels | " + " | ".join(names) + " |",
        "|---|---|---|" + "---|" * len(names),
        *rows,
        "",
    ]


def _target_table(caption: str, verdicts: list[Verdict], tally: str) -> list[str]:
    """The return target's table of each arm (:func:`_loss_verdicts`' rows) and its tally."""
    return [
        caption,
        "",
        "| arm | task | bar | random at 2,000 | queried at 400 | fewest queried labels as "
        "good | target |",
        "|---|---|---|---|---|---|---|",
        *[row for _, _, row, _, _ in verdicts],
        "",
        f"Tasks where queried labels reached the bar within 400: {tally}.",
        "",
    ]


def _tally(verdicts: list[Verdict], names: list[str], sep: str = ": ") -> str:
    """Each arm's tasks where its queried labels reached the bar within 400, as words."""
    out = []
    for name in names:
        mine = [(task, met) for arm, task, _, met, _ in verdicts if arm == name]
        if mine:
            hit = [task for task, met in mine if met]
            out.append(
                f"{name}{sep}{len(hit)} of {len(mine)}" + (f" ({', '.join(hit)})" if hit else "")
            )
    return "; ".join(out)


def _epoch_limits(arms: list[tuple[str, str, Runs]]) -> str:
    """How many members of the Huber arm's queried runs at 400 labels trained to their task's
    epoch limit (stopped by it, not by early stopping), as the page's words."""
    huber = _arm(arms, HUBER_ARM)
    parts = []
    for task in TASKS:
        rows = huber.get((task, "return", "queried"), {}).get(RETURN_TARGET_QUERIED, [])
        runs = [e for r in rows for e in r.get("epochs_run", [])]
        if runs:
            limit = recipe_for(task, "csc").max_epochs
            hit = sum(e >= limit for e in runs)
            parts.append(f"{task} {hit} of {len(runs)} to its {limit}")
    if not parts:
        return "more epochs a budget"
    return (
        "with the Huber loss at 400 queried labels, the members that trained to the recipe's "
        "epoch limit, not stopped early: " + ", ".join(parts)
    )


def _queried_over_random(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """For each arm with queried and random runs at 400: in how many seeds the queried
    labels' per-step Pearson was above the random labels'."""
    out = []
    for _, name, data in arms:
        counts = [
            _wins(
                data.get((task, "return", "queried"), {}).get(RETURN_TARGET_QUERIED, []),
                data.get((task, "return", "random"), {}).get(RETURN_TARGET_QUERIED, []),
            )
            for task in TASKS
        ]
        wins, total = sum(w for w, _ in counts), sum(t for _, t in counts)
        if total:
            out.append(f"{name} {wins} of {total}")
    return out


def loss_lines(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """The section on the return-label runs with the Huber loss (``arms``: (folder, name,
    records) of each arm that ran, the control first), with the return target read off each;
    nothing where none ran."""
    if not arms:
        return []
    names = [name for _, name, _ in arms]
    rows = _cell_rows(arms)
    verdicts = _loss_verdicts(arms)
    ahead = _seed_by_seed(arms)
    unsteady = [words for *_, words in verdicts if words is not None]
    tally = _tally(verdicts, names)
    what = "; ".join(f"*{name}*: {words}" for (folder, name, words) in LOSS_ARMS if name in names)
    limits = _epoch_limits(arms)
    over = _queried_over_random(arms)
    command = (
        "python -m experiments.label_efficiency run --task T --kind return --strategy S "
        f"--seed N --huber {HUBER} --out runs/label_efficiency_huber"
    )
    return [
        "## Return labels with a Huber loss",
        "",
        "The return-label runs again, trained on the Huber loss instead of the squared error: "
        f"quadratic within {HUBER} of the training returns' standard deviation, linear beyond "
        "(`TrainConfig.return_huber`; the validation criterion the same loss). Why: the "
        "labeller swaps a tenth of the returns for another episode's (the paper's label "
        "noise), a swapped label's error is of the order of the returns' spread, and under "
        "the squared error the few swapped labels pull hardest: at 400 labels, about 36 of the "
        "360 training labels and about 4 of the 40 validation labels, which the early-stopping "
        "criterion then weighs most. Beside them the same runs with the squared error on the "
        "same machine (the control: the study's own runs ran on another), and, with the "
        f"Huber loss, two levers for the queried runs: longer training ({limits}) and queries "
        f"asked in smaller steps. The arms: {what}. `{command}` (every arm's list: "
        "`experiments/scripts/label_efficiency_huber.sh`; records in "
        + ", ".join(f"runs/{folder}/" for folder, _, _ in arms)
        + "). `spectator train --return-huber 0.5` trains a served model so.",
        "",
        *_arm_table(names, rows),
        *(
            [
                "Seed by seed (the same labels and starts, the same machine), per-step "
                "Pearson: " + "; ".join(ahead) + ". Queried labels at 400 above random ones "
                "at 400, seed by seed: " + "; ".join(over) + ".",
                "",
            ]
            if ahead
            else []
        ),
        *_target_table(
            "The return target read off each arm: its queried labels at 400 against random "
            "labels at 2,000 trained the same way (the arms without random runs: against the "
            "Huber arm's), per-step Pearson / reward MSE, medians:",
            verdicts,
            tally,
        ),
        *(
            [
                "Reached below 400 but not at 400 itself (the rule counts the fewest labels as "
                "good; a run that fitted at one budget can stall at the next, as Timer's do): "
                + "; ".join(unsteady)
                + ".",
                "",
            ]
            if unsteady
            else []
        ),
    ]


def loss_summary(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """One README line: the Huber loss's gain at 2,000 random labels and the return target
    read off each arm, or nothing where none ran."""
    if not arms:
        return []
    control, huber = _arm(arms, LOSS_ARMS[0][1]), _arm(arms, HUBER_ARM)
    gains = []
    for task in TASKS:
        key = (task, "return", "random")
        a = control.get(key, {}).get(RETURN_TARGET_BUDGET, [])
        b = huber.get(key, {}).get(RETURN_TARGET_BUDGET, [])
        if a and b:
            gains.append(
                f"{task} {_fmt(_median(a, 'reward_pearson'))} → "
                f"{_fmt(_median(b, 'reward_pearson'))}"
            )
    verdicts = _loss_verdicts(arms)
    unsteady = [words for *_, words in verdicts if words is not None]
    reached = _tally(verdicts, [name for _, name, _ in arms], " ")
    return [
        "",
        f"With a Huber return loss at {HUBER} (`spectator train --return-huber {HUBER}`; the "
        "page's section *Return labels with a Huber loss*), random return labels at 2,000 "
        "fitted better than with the squared error on the same machine (median per-step "
        "Pearson, " + ", ".join(gains) + "). The return target, queried labels at 400 against "
        f"random ones at 2,000 trained the same way, on the tasks each arm ran: {reached}."
        + (
            " Reached below 400 but not at 400 itself: " + "; ".join(unsteady) + "."
            if unsteady
            else ""
        ),
    ]


#: The runs that ask whether the labeller's noise is what 400 labels lack, all with the Huber
#: loss on one machine (experiments/scripts/label_efficiency_noise.sh): the control (the Huber
#: arm rerun there), the oracle's own returns, and suspect labels left out.
CLEAN_CUT = 3.0
NOISE_CONTROL = "Huber 0.5 (control)"
NOISE_ARMS = (
    ("label_efficiency_huber_rerun", NOISE_CONTROL, "the Huber arm's runs again"),
    (
        "label_efficiency_clean",
        "noiseless labels",
        "the oracle's own returns, no label another episode's (`--flip 0`)",
    ),
    (
        "label_efficiency_clean3",
        "suspects left out",
        f"the noisy labels, each budget trained twice, the second time without the labels "
        f"whose residual under the first ensemble is beyond {CLEAN_CUT:g} robust scales "
        f"(`--clean {CLEAN_CUT:g}`; experiments/label_efficiency/study.py's `unsuspected`)",
    ),
)


def _pearson(data: Runs, task: str, strategy: str, labels: int) -> float | None:
    """The median per-step Pearson of ``data``'s return-label runs of one cell."""
    return _median(data.get((task, "return", strategy), {}).get(labels, []), "reward_pearson")


def _noise_figures(
    arms: list[tuple[str, str, Runs]],
) -> list[tuple[str, float, float, float, float | None]]:
    """For each task with them: (task, the control's random labels at 400, its random labels
    at 2,000, the noiseless random labels at 400, the noiseless queried labels at 400 or
    None), median per-step Pearson."""
    control, clean = _arm(arms, NOISE_CONTROL), _arm(arms, NOISE_ARMS[1][1])
    out = []
    for task in TASKS:
        low = _pearson(control, task, "random", RETURN_TARGET_QUERIED)
        high = _pearson(control, task, "random", RETURN_TARGET_BUDGET)
        quiet = _pearson(clean, task, "random", RETURN_TARGET_QUERIED)
        if low is not None and high is not None and quiet is not None:
            asked = _pearson(clean, task, "queried", RETURN_TARGET_QUERIED)
            out.append((task, low, high, quiet, asked))
    return out


def _gap_shares(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """For each task (:func:`_noise_figures`): the random labels at 400 under the control and
    without noise, against the control's at 2,000, the share of the gap from 400 to 2,000
    that the noise makes, and the noiseless queried labels at 400."""
    out = []
    for task, low, high, quiet, asked in _noise_figures(arms):
        if high <= low:
            share = "no gap: 2,000 labels no better"
        elif quiet < low:
            share = "the noiseless runs below the noisy ones"
        else:
            share = f"{(quiet - low) / (high - low):.0%} of the gap"
        out.append(
            f"{task}: {_fmt(low)} noisy, {_fmt(quiet)} noiseless at 400, {_fmt(high)} noisy at "
            f"2,000 ({share})"
            + ("" if asked is None else f"; noiseless queried labels at 400 {_fmt(asked)}")
        )
    return out


def _reach_words(arms: list[tuple[str, str, Runs]]) -> str:
    """In how many tasks noiseless random labels at 400 fitted at least as well as the
    control's noisy ones at 2,000, as words."""
    figures = _noise_figures(arms)
    if not figures:
        return ""
    reached = [task for task, _, high, quiet, _ in figures if quiet >= high]
    total = len(figures)
    which = f" ({', '.join(reached)})" if reached else ""
    return (
        f"Without noise, 400 random labels fitted as well as the noisy labeller's 2,000 on "
        f"{len(reached)} of {total} tasks{which}."
    )


def _left_out(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """What the suspect-label arm left out at 400 labels, each task and strategy summed over
    the seeds: labels left out, how many of them were wrong, and the wrong labels kept."""
    data = _arm(arms, NOISE_ARMS[2][1])
    out = []
    for task in TASKS:
        for strategy in STRATEGIES:
            rows = data.get((task, "return", strategy), {}).get(RETURN_TARGET_QUERIED, [])
            info = [r["cleaned"] for r in rows if "cleaned" in r]
            if not info:
                continue
            left = sum(i["left_out"] for i in info)
            wrong = sum(i["left_out_wrong"] for i in info)
            kept = sum(i["kept_wrong"] for i in info)
            out.append(
                f"| {task} | {strategy} | {len(info)} | {left} | {wrong} | {kept} | "
                f"{wrong / left:.0%} | {wrong / max(wrong + kept, 1):.0%} |"
                if left
                else f"| {task} | {strategy} | {len(info)} | 0 | 0 | {kept} | – | 0% |"
            )
    return out


def noise_lines(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """The section on the noiseless and suspect-label runs beside their control (``arms``:
    (folder, name, records) of each arm that ran, the control first); nothing where none
    ran."""
    if not arms:
        return []
    names = [name for _, name, _ in arms]
    rows = _cell_rows(arms)
    control = _arm(arms, NOISE_CONTROL)
    ahead = [
        f"{name} above the control: " + ", ".join(parts)
        for _, name, data in arms[1:]
        if (parts := _cell_wins(data, control))
    ]
    verdicts = _loss_verdicts(arms, NOISE_CONTROL)
    tally = _tally(verdicts, names)
    unsteady = [words for *_, words in verdicts if words is not None]
    what = "; ".join(f"*{name}*: {words}" for (_, name, words) in NOISE_ARMS if name in names)
    gaps, left = _gap_shares(arms), _left_out(arms)
    command = (
        "python -m experiments.label_efficiency run --task T --kind return --strategy S "
        f"--seed N --huber {HUBER} --clean {CLEAN_CUT:g} --out runs/label_efficiency_clean3"
    )
    return [
        "## Noise or number: noiseless labels, and suspect labels left out",
        "",
        "With the Huber loss, queried labels at 400 still fell short of random ones at 2,000. "
        "Is it the labeller's noise that 400 labels cannot average away, or their number? "
        "The same runs again on one machine, all with the Huber loss: the labeller without its "
        "noise (what the gap would be with a perfect labeller), and the noisy labeller with the "
        "labels the model finds suspect left out (what a user can do about noise without "
        f"knowing which labels are wrong). The arms: {what}. `{command}` (every arm's list: "
        "`experiments/scripts/label_efficiency_noise.sh`; records in "
        + ", ".join(f"runs/{folder}/" for folder, _, _ in arms)
        + ").",
        "",
        *_arm_table(names, rows),
        *(
            [
                "Seed by seed (the same labels asked and starts), per-step Pearson: "
                + "; ".join(ahead)
                + ".",
                "",
            ]
            if ahead
            else []
        ),
        *(
            [
                "What the noise costs at 400 random labels (median per-step Pearson): "
                + "; ".join(gaps)
                + ". "
                + _reach_words(arms),
                "",
            ]
            if gaps
            else []
        ),
        *(
            [
                "What the suspect-label rule left out at 400 labels (each budget's labels, "
                "training and validation together; summed over the seeds): labels left out, "
                "how many of them were wrong (another episode's return, and not by chance "
                "the same), the wrong labels it kept, and the rule's precision (wrong among "
                "those left out) and recall (wrong labels left out among all wrong ones):",
                "",
                "| task | strategy | seeds | left out | of them wrong | wrong kept | "
                "precision | recall |",
                "|---|---|---|---|---|---|---|---|",
                *left,
                "",
            ]
            if left
            else []
        ),
        *_target_table(
            "The return target read off each arm: its queried labels at 400 against its own "
            "random labels at 2,000, per-step Pearson / reward MSE, medians:",
            verdicts,
            tally,
        ),
        *(
            ["Reached below 400 but not at 400 itself: " + "; ".join(unsteady) + ".", ""]
            if unsteady
            else []
        ),
    ]


def noise_summary(arms: list[tuple[str, str, Runs]]) -> list[str]:
    """One README line: the noise's share of the gap and the return target read off the
    noiseless and suspect-label arms, or nothing where none ran."""
    if not arms:
        return []
    reached = _tally(_loss_verdicts(arms, NOISE_CONTROL), [name for _, name, _ in arms], " ")
    gaps = _gap_shares(arms)
    return [
        "",
        "Noise or number (the page's section *Noise or number*; Huber loss, one machine): "
        + (f"per-step Pearson, {'; '.join(gaps)}. {_reach_words(arms)} " if gaps else "")
        + f"The return target, queried labels at 400 against random ones at 2,000 of the "
        f"same arm: {reached}.",
    ]


WHERE_RUNS = "label_efficiency_where"


def load_where(folder: Path) -> dict[tuple[str, int], list[dict[str, Any]]]:
    """The records of experiments/label_efficiency/where.py in ``folder``: (task, labels) →
    the rounds of every seed (nothing where the folder does not exist)."""
    out: dict[tuple[str, int], list[dict[str, Any]]] = {}
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*-s*.json")):
        record = json.loads(path.read_text())
        for row in record["rounds"]:
            out.setdefault((record["task"], row["labels"]), []).append(row)
    return out


def _where_cell(rows: list[dict[str, Any]], kind: str) -> str:
    cells = [r[kind] for r in rows if r[kind].get("steps")]
    if not cells:
        return "–"
    pred, true = _median(cells, "mean_pred"), _median(cells, "mean_true")
    share = _median(cells, "error_share")
    assert share is not None
    return f"{_fmt(pred, 2)} for {_fmt(true, 2)}; {share:.0%}"


def where_lines(where: dict[tuple[str, int], list[dict[str, Any]]]) -> list[str]:
    """The section on where the noiseless labels' models go wrong, step by step; nothing
    where none ran."""
    if not where:
        return []
    kinds = [k for k in KINDS_OF_STEP if any(r[k].get("steps") for v in where.values() for r in v)]
    rows = [
        f"| {task} | {n:,} | {len(rows)} | {_fmt(_median(rows, 'reward_pearson'))} | "
        + " | ".join(_where_cell(rows, k) for k in kinds)
        + " |"
        for (task, n), rows in sorted(
            where.items(), key=lambda kv: (TASKS.index(kv[0][0]), kv[0][1])
        )
    ]
    return [
        "### Where the fit falls short, step by step",
        "",
        "The noiseless labels' ensembles again (random labels, the Huber loss), their test "
        "steps split by what the oracle pays there: every reward of these tasks is paid inside "
        "the treasure box, and the hidden state decides what (Key: nothing until the key is "
        "picked up; Charger: the charge banked so far; Timer: −1 for the first 50 steps, +1 "
        "after). A model that has the box but not the hidden state predicts about the box's "
        "average on every box step: too little where paid, too much where unpaid. Each cell: "
        "the median over the seeds of the mean predicted reward for the mean true one, and "
        "that kind's share of the squared error over all test steps. `python -m "
        "experiments.label_efficiency where --task T --seed N` "
        "(experiments/label_efficiency/where.py; records in runs/label_efficiency_where/).",
        "",
        "| task | labels | seeds | per-step Pearson | " + " | ".join(kinds) + " |",
        "|---|---|---|---|" + "---|" * len(kinds),
        *rows,
        "",
    ]


RECHECK_RUNS = "label_efficiency_recheck"


def load_recheck(folder: Path) -> dict[str, list[dict[str, Any]]]:
    """The records of experiments/label_efficiency/recheck.py in ``folder``, by task (nothing
    where the folder does not exist)."""
    out: dict[str, list[dict[str, Any]]] = {}
    if folder.is_dir():
        for path in sorted(folder.glob("*-s*.json")):
            record = json.loads(path.read_text())
            out.setdefault(record["task"], []).append(record)
    return out


def recheck_lines(records: dict[str, list[dict[str, Any]]]) -> list[str]:
    """The subsection on how many wrong labels the residuals' ranking finds; nothing where
    none ran."""
    if not records:
        return []
    first = next(iter(records.values()))[0]
    ks = list(first["top"][RANKINGS[0]])
    rows = []
    for task in (t for t in TASKS if t in records):
        runs = records[task]
        labels = sum(r["labels"] for r in runs)
        wrong, far = sum(r["wrong"] for r in runs), sum(r["far_wrong"] for r in runs)
        for ranking in RANKINGS:
            cells = []
            for k in ks:
                found = sum(r["top"][ranking][k]["wrong"] for r in runs)
                found_far = sum(r["top"][ranking][k]["far_wrong"] for r in runs)
                checked = int(k) * len(runs)
                cells.append(
                    f"{found} of {checked} ({found / checked:.0%}); far {found_far} of {far} "
                    f"({found_far / max(far, 1):.0%})"
                )
            rows.append(
                f"| {task} | {len(runs)} | {wrong} of {labels} ({far} far) | {ranking} | "
                + " | ".join(cells)
                + " |"
            )
    shares = ", ".join(f"{f:.0%}" for f in TOP)
    return [
        "### Labels to re-check",
        "",
        "A person can re-check a label the automatic rule would have left out. How many wrong "
        f"labels would re-checking the first {shares} of a ranking find? The study's ensemble "
        f"on {first['labels']} random noisy labels (the Huber loss), each task and seed, its "
        "labels (training and validation) ranked by their residual |label − the members' mean "
        "predicted return|, or by that residual over the members' spread (√(std² + (0.05 · "
        "the labels' std)²): a label far from a prediction the members agree on first). "
        f"*Far* wrong labels are more than {FAR:g} of the labels' std from the truth (a swap "
        "between two episodes of about the same return does little harm and cannot be told "
        "apart). Summed over the seeds: the wrong labels among those re-checked (precision) "
        "and the far wrong ones found of all far wrong ones (recall). `python -m "
        "experiments.label_efficiency recheck --task T --seed N` "
        "(experiments/label_efficiency/recheck.py; records in runs/label_efficiency_recheck/).",
        "",
        "| task | seeds | wrong labels | ranked by | "
        + " | ".join(f"first {int(k):,} a seed" for k in ks)
        + " |",
        "|---|---|---|---|" + "---|" * len(ks),
        *rows,
        "",
    ]


def recheck_summary(records: dict[str, list[dict[str, Any]]]) -> list[str]:
    """One README line: the far wrong labels a re-check of the first tenth of the labels,
    ranked by residual, would find on each task; nothing where none ran."""
    share = 0.1
    parts, sizes = [], set()
    for task in (t for t in TASKS if t in records):
        runs = records[task]
        k = str(round(share * runs[0]["labels"]))
        if any(k not in r["top"][RANKINGS[0]] for r in runs):
            continue
        far = sum(r["far_wrong"] for r in runs)
        found = sum(r["top"][RANKINGS[0]][k]["far_wrong"] for r in runs)
        parts.append(f"{task} {found} of {far} ({found / max(far, 1):.0%}, {len(runs)} seeds)")
        sizes |= {r["labels"] for r in runs}
    if not parts:
        return []
    return [
        "",
        f"Re-checking the first {share:.0%} of {'/'.join(map(str, sorted(sizes)))} noisy "
        "return labels ranked by their residual under the model trained on them (the page's "
        "section *Labels to re-check*) would find, of the far wrong labels, summed over the "
        "seeds: " + ", ".join(parts) + ".",
    ]


def write_report(
    runs: Path, docs: Path, readme: Path | None = None, variants: Path | None = None
) -> Path:
    """Writes the page (and its plots) from the study's records in ``runs``, the other rules'
    from ``variants`` (by default ``label_efficiency_variants`` beside ``runs``)."""
    data = load_runs(runs)
    variants = runs.parent / "label_efficiency_variants" if variants is None else variants
    docs.mkdir(parents=True, exist_ok=True)
    plots = {k: _plot(data, k, docs / f"label-efficiency-{k}.png") for k in KINDS}
    lines = [
        "# How few labels? Queried against random, for each label kind",
        "",
        "<!-- Generated by `python -m experiments.label_efficiency report` from "
        "runs/label_efficiency/: do not edit by hand. -->",
        "",
        "Issue 21's study: on Key, Charger and Timer, with noisy oracle labellers, the per-step "
        "fit of a served reward model against the number of labels it learnt from, for "
        "return labels, pairwise preferences and good / neutral / bad ratings, the labels "
        "drawn at random or proposed by `GET /v1/queries`' strategy.",
        "",
        "Reproduce (resumable, two runs at a time, several hours of a 2-core machine for "
        "the whole list):",
        "",
        "<!-- example: quick timeout=600",
        "spectator data generate key -n 700 -s 21 -o /tmp/le-data/key.npz -q",
        "python -m experiments.label_efficiency run --task key --kind return --strategy "
        "queried --seed 0 --budgets 20 40 --data /tmp/le-data --out /tmp/le-runs",
        "python -m experiments.label_efficiency report --runs /tmp/le-runs --docs /tmp/le-docs",
        "-->",
        "```bash",
        "experiments/scripts/label_efficiency.sh       # the study's runs (resumable)",
        "experiments/scripts/label_efficiency_rl.sh    # the RL result",
        "python -m experiments.label_efficiency report --readme README.md",
        "```",
        "",
        "## Set-up",
        "",
        "- **Data**: per task 6,000 random-policy bags (`spectator data generate <task> -n "
        "6000 -s 21 -o data/le/<task>.npz`); 500 are the test bags, the other 5,500 the "
        "pool of stored, unlabelled episodes that labels are asked about.",
        "- **Labellers** (`experiments/label_efficiency/labellers.py`): returns with the "
        "paper's label noise at 10 % (a tenth of the labels are another episode's return); "
        "preferences from a Bradley–Terry labeller, P(a ≻ b) = σ((R_a − R_b)/β), β a tenth "
        "of the pool's return std (ties when the returns are equal); ratings against the "
        "pool's return tertiles, each threshold moved by Gaussian noise of a tenth of the "
        "return std for each rating. The labellers' measured error rates are in the table.",
        f"- **Model**: an ensemble of {MEMBERS} CSC members trained together on the labels "
        "alone, at the task's CSC recipe with a user task's batch size for that many "
        "training labels; every tenth label is a validation label (early stopping); "
        "retrained from scratch at each budget. Scored as served: the members' mean "
        "per-step reward on the test bags' steps against the oracle's.",
        "- **Strategies**: *random*, the first n of a random order of the pool (of its "
        "pairs); *queried*, the first budget random (the same labels), then at each budget "
        "the next budget's new labels picked by `service/labels/query_select.py` (the "
        "members' return std for an episode, their Bradley–Terry disagreement for a pair, "
        "greedily with the diversity rule) from the model just trained.",
        "- **Seeds**: a seed fixes a run's random order, its labeller's noise and its "
        "members' starts; the tables give how many ran each cell (n). Return labels have "
        "seeds 0, 1 and 2 (seed 2 added on 2026-12-18, `experiments/scripts/"
        "label_efficiency.sh`'s later additions), as have the queried pairs of Key and "
        "Charger, the preference target's cells.",
        "- **Fit**: per-step Pearson correlation with the oracle's rewards for every kind "
        "(preferences and ratings fix the reward only up to an increasing map, so their "
        "models are judged by correlation); for return labels also the per-step reward MSE "
        "(label-scaled), the paper's figure.",
        "",
        "## Targets",
        "",
    ]
    targets = target_lines(with_hedged(data, variants))
    lines += targets
    bias2 = _load_if(runs.parent / FORGET_BIAS_RUNS)
    lines += ["", *reading_lines(data), *variant_lines(variants, data)]
    agreed = _load_if(runs.parent / AGREEMENT_RUNS)
    lines += [*forget_bias_lines(bias2, data), *agreement_lines(agreed, bias2)]
    capped, control = _load_if(runs.parent / BATCH_RUNS), _load_if(runs.parent / BATCH_CONTROL_RUNS)
    lines += batch_lines(capped, control, bias2)
    larger = _load_if(runs.parent / MEMBERS_RUNS)
    lines += members_lines(larger, control, bias2)
    arms = [
        (folder, name, _load_if(runs.parent / folder))
        for folder, name, _ in LOSS_ARMS
        if (runs.parent / folder).is_dir()
    ]
    lines += loss_lines(arms)
    noise = [
        (folder, name, _load_if(runs.parent / folder))
        for folder, name, _ in NOISE_ARMS
        if (runs.parent / folder).is_dir()
    ]
    lines += noise_lines(noise)
    lines += where_lines(load_where(runs.parent / WHERE_RUNS))
    rechecked = load_recheck(runs.parent / RECHECK_RUNS)
    lines += recheck_lines(rechecked)
    lines += ["## Curves", ""]
    for kind in KINDS:
        if plots[kind]:
            lines += [f"![{kind} labels](label-efficiency-{kind}.png)", ""]
    lines += [
        "## Every figure",
        "",
        "Medians over the seeds run (n); time is one run's training, one thread, "
        "the machine shared.",
        "",
        "| task | kind | strategy | labels | n | per-step Pearson | per-step reward MSE | "
        "MSE after the best affine map | label error | train s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        for kind in KINDS:
            for strategy in STRATEGIES:
                for n, rows in sorted(data.get((task, kind, strategy), {}).items()):
                    mse = _fmt(_median(rows, "reward_mse")) if kind == "return" else "–"
                    err = _median(rows, "label_error")
                    lines.append(
                        f"| {task} | {kind} | {strategy} | {n:,} | {len(rows)} | "
                        f"{_fmt(_median(rows, 'reward_pearson'))} | {mse} | "
                        f"{_fmt(_median(rows, 'reward_affine_mse'))} | "
                        f"{'–' if err is None else f'{err:.0%}'} | "
                        f"{_fmt(_median(rows, 'seconds'), 3)} |"
                    )
    lines.append(_rl_section())
    budgets = ", ".join(f"{b:,}" for b in BUDGETS)
    lines += [f"Budgets on the ladder: {budgets}.", ""]
    page = docs / "label-efficiency.md"
    page.write_text("\n".join(lines))
    if readme is not None:
        command = "python -m experiments.label_efficiency report --readme README.md"
        body = "\n".join(
            [
                *targets,
                *forget_bias_summary(bias2),
                *agreement_summary(agreed),
                *batch_summary(capped, control),
                *members_summary(larger),
                *loss_summary(arms),
                *noise_summary(noise),
                *recheck_summary(rechecked),
                _rl_section().replace("\n## ", "\n### "),
                "",
            ]
        )
        write_section(readme, "label-efficiency", f"{body}\nFrom `{command}`.\n")
    return page
