"""The paper-comparison results pages: docs/paper/results.md and README.md's results section.

``python -m experiments.results_table --runs runs --out docs/paper/results.md --readme README.md``
reads the finished runs (:func:`spectator.training.shipping.collect_runs`) and writes their
test-split figures as mean ± SEM over repeats beside the paper's
(:mod:`experiments.paper_figures`), with the training recipes; :func:`readme_summary` is the
README's reward-MSE section. Shipping the best repeats is the library's
(``spectator evaluate --ship``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.doc_sections import write_section
from experiments.paper_figures import PAPER_MSE
from spectator.models import ARCH_TITLES, ARCHITECTURES
from spectator.training.shipping import collect_runs

__all__ = [
    "Summary",
    "main",
    "readme_summary",
    "results_markdown",
    "summarise",
]

TOY_TASKS = ("toggle_switch", "push_switch", "dial")
RL_TASKS = ("timer", "moving", "key", "charger", "lunar_lander")
TITLES = {
    "toggle_switch": "Toggle",
    "push_switch": "Push",
    "dial": "Dial",
    "timer": "Timer",
    "moving": "Moving",
    "key": "Key",
    "charger": "Charger",
    "lunar_lander": "Lunar Lander",
}
# Lunar Lander reward MSE is quoted in units of 1e-5 (on labels ÷100), as in the paper.
REWARD_UNIT = {"lunar_lander": 1e5}


@dataclass(frozen=True)
class Summary:
    n: int
    mean: float
    sem: float


def summarise(values: list[float]) -> Summary:
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return Summary(len(values), statistics.fmean(values), sem)


def _fmt(x: float) -> str:
    if x != x:  # NaN
        return "–"
    if x == 0 or 1e-3 <= abs(x) < 1e4:
        return f"{x:.3f}" if abs(x) < 100 else f"{x:.1f}"
    return f"{x:.2e}"


def _cell(runs: list[dict[str, Any]] | None, task: str, arch: str, metric: str) -> str:
    paper = PAPER_MSE.get(task, {}).get(arch, {}).get(metric)
    paper_text = f"{_fmt(paper[0])} ± {_fmt(paper[1])}" if paper else "–"
    if not runs:
        return f"not run ({paper_text})"
    unit = REWARD_UNIT.get(task, 1.0) if metric == "reward" else 1.0
    s = summarise([r[f"test_{metric}_mse"] * unit for r in runs])
    mark = ""
    if paper is not None:
        # The paper prints three decimals: 0.000 means below 0.0005.
        limit = max(paper[0] + (0 if arch == "csc" else paper[1]), 5e-4)
        mark = " ✓" if s.mean <= limit else " ✗"
    return f"**{_fmt(s.mean)} ± {_fmt(s.sem)}**{mark} ({paper_text}) n={s.n}"


def _table(
    found: dict[tuple[str, str], list[dict[str, Any]]], tasks: tuple[str, ...], metric: str
) -> str:
    header = ["model", *(TITLES[t] for t in tasks)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for arch in ARCHITECTURES:
        cells = [_cell(found.get((t, arch)), t, arch, metric) for t in tasks]
        lines.append(f"| {ARCH_TITLES[arch]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: How the recipe table names a :class:`~spectator.training.mil_training.TrainConfig` field.
_FIELD_TITLES = {"max_epochs": "epochs", "restarts": "starts", "batch_size": "batch"}


def _both(csc: float, other: float, spec: str) -> str:
    """One figure where CSC and the baselines share it, else ``csc / others``."""
    return f"{csc:{spec}}" if csc == other else f"{csc:{spec}} / {other:{spec}}"


def recipes_markdown() -> str:
    """The training recipes (training/recipes.py) as a table, so the page says what ran."""
    from spectator.training.recipes import BASELINE_OVERRIDES, RECIPES, baseline_recipe

    lines = [
        "| task | lr (CSC / others) | batch (CSC / others) | epochs (CSC / others) | patience "
        "| cosine floor | encoder start "
        "| starts (CSC / others) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, csc in RECIPES.items():
        other = baseline_recipe(task)
        start = (
            "torch default" if csc.encoder_active is None else f"{csc.encoder_active:.0%} active"
        )
        lines.append(
            f"| {TITLES[task]} | {_both(csc.lr, other.lr, '.3g')} | "
            f"{_both(csc.batch_size, other.batch_size, 'd')} | {csc.max_epochs} / "
            f"{other.max_epochs} | {csc.patience} | {csc.min_lr_ratio:g} × lr | {start} | "
            f"{csc.restarts} / {other.restarts} |"
        )
    arch_titles: dict[str, str] = {str(k): v for k, v in ARCH_TITLES.items()}
    for (task, arch), fields in BASELINE_OVERRIDES.items():
        changed = ", ".join(
            f"encoder start {v:.0%} active"
            if k == "encoder_active"
            else f"{_FIELD_TITLES.get(k, k)} {v:g}"
            for k, v in fields.items()
        )
        lines.append(f"\n{TITLES[task]}, {arch_titles[arch]}: {changed} (instead of the above).")
    return "\n".join(lines) + "\n"


def results_markdown(found: dict[tuple[str, str], list[dict[str, Any]]], command: str) -> str:
    return (
        "# Reward-model results\n\n"
        f"Produced by `{command}` from the finished runs of `spectator train` (one line per "
        "task and architecture in `experiments/scripts/train_all.sh`).\n\n"
        "Test-split MSE, **mean ± SEM over our repeats** (bold), then the paper's figure in "
        "brackets and the number of repeats. ✓: at or below the paper's mean (CSC) or its "
        "mean plus one SEM (other architectures); ✗: missed. Return MSE is the mean over "
        "bags; reward MSE is pooled over every step of every test bag. Lunar Lander figures "
        "are on labels ÷100, its reward MSE in units of 1e-5, as in the paper.\n\n"
        "## Toy datasets (Early et al. 2022, Table A6)\n\n### Return MSE\n\n"
        + _table(found, TOY_TASKS, "return")
        + "\n### Reward MSE\n\n"
        + _table(found, TOY_TASKS, "reward")
        + "\nThe Instance Space NN has no memory, so on Push and Dial no training takes its "
        "return MSE below that of the best additive predictor `Σ_t f(s_t)`: "
        "[memoryless_fit.md](memoryless_fit.md) fits one by least squares on each repeat's "
        "split (`python -m experiments.memoryless_fit --runs runs "
        "--doc docs/paper/memoryless_fit.md`)."
        "\n\n## RL tasks\n\n### Return MSE\n\n"
        + _table(found, RL_TASKS, "return")
        + "\n### Reward MSE (Lunar Lander in units of 1e-5)\n\n"
        + _table(found, RL_TASKS, "reward")
        + "\n## Training recipes\n\n"
        "Adam on the bag-return MSE, gradient norm clipped at 1, cosine decay of the learning "
        "rate to the floor over the epoch limit, early stopping on the validation return MSE "
        "restoring the best epoch (`training/recipes.py` says why each choice was made; "
        "*encoder start*: `training/relu_init.py`; *starts*: independent initialisations "
        "per run, the one with the lowest validation return MSE kept, each start's figures in "
        "the run's `metrics.json`; start 0 is the one-start run, so a run trained before its "
        "recipe asked for more starts was extended with the missing ones, not retrained). "
        "Each run's checkpoint records its full configuration; newer runs also record the "
        "code revision (`metrics.json`), and use a numpy-drawn dropout mask "
        "(`spectator.models.mil_reward_model.FastDropout`, same rate) where older runs used "
        "torch's.\n\n" + recipes_markdown()
    )


def readme_summary(found: dict[tuple[str, str], list[dict[str, Any]]], command: str) -> str:
    """The reward-MSE tables of :func:`results_markdown`, for README.md's results section."""
    return (
        "Reward MSE on the test splits, mean ± SEM over our repeats (bold), the paper's "
        "figure in brackets; ✓/✗ against the paper (docs/paper/results.md says how). Toy datasets:"
        "\n\n"
        + _table(found, TOY_TASKS, "reward")
        + "\nRL tasks (Lunar Lander in units of 1e-5):\n\n"
        + _table(found, RL_TASKS, "reward")
        + f"\nFrom `{command}`; return MSE and details in docs/paper/results.md.\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.results_table",
        description="Write docs/paper/results.md (and README's results section) from the runs.",
    )
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="runs of spectator train")
    parser.add_argument(
        "--out", type=Path, default=Path("docs/paper/results.md"), help="page to write"
    )
    parser.add_argument(
        "--readme", type=Path, help="also rewrite this file's `results` section (README.md)"
    )
    args = parser.parse_args(argv)
    found = collect_runs(args.runs)
    if not found:
        print(f"error: no finished runs under {args.runs}", file=sys.stderr)
        return 2
    command = f"python -m experiments.results_table --runs {args.runs} --out {args.out}"
    command += f" --readme {args.readme}" if args.readme else ""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(results_markdown(found, command))
    print(f"wrote {args.out} from {sum(len(v) for v in found.values())} runs")
    if args.readme is not None:
        try:
            write_section(args.readme, "results", readme_summary(found, command))
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote the results section of {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
