"""Label noise (Early et al. 2022, §4.4): reward MSE against the fraction of permuted labels.

Holds :func:`noise_table` and :func:`write_noise_report`; run as
``python -m experiments.label_noise [--runs runs]`` after ``experiments/scripts/label_noise.sh``.
Noise 0 is the main sweep's runs (``runs/<task>/<arch>/rNN``, start 0 of those that train several,
as every noisy run trains one); noise F>0 lives in ``runs/<task>/<arch>/noiseF/rNN``. Writes
``docs/paper/label_noise.md`` and ``docs/paper/label_noise.png`` (mean ± SEM over repeats).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

__all__ = ["noise_table", "write_noise_report"]

NOISE_LEVELS = (0.0, 0.1, 0.2, 0.3, 0.5)


def _one_start(metrics: dict[str, Any], key: str) -> float:
    """A run's ``key`` as one start would have scored it: the label-noise runs train one
    start, so a main run that kept the best of several gives its start 0 (the one-start
    run) here, where its record has the figure."""
    starts = metrics.get("starts") or [{}]
    return float(starts[0].get(key, metrics[key]))


def _metric(paths: list[Path], key: str) -> tuple[float, float, int] | None:
    values = [_one_start(json.loads(p.read_text()), key) for p in paths]
    if not values:
        return None
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else 0.0
    return statistics.fmean(values), sem, len(values)


def _level_dir(task_dir: Path, arch: str, noise: float) -> Path:
    return task_dir / arch if noise == 0 else task_dir / arch / f"noise{noise:g}"


def recipe_note(runs: Path, task: str, arch: str = "csc", repeats: int = 3) -> str | None:
    """How the recipes of a task's runs differ between noise levels (from each checkpoint's
    metadata), e.g. ``noise 0: max_epochs 300; noise 0.1–0.5: max_epochs 150``; ``None``
    when every level was trained with the same recipe."""
    from spectator.models import read_checkpoint
    from spectator.training.runs import RECIPE_FIELDS

    recipes: dict[float, set[tuple[object, ...]]] = {}
    for noise in NOISE_LEVELS:
        for k in range(repeats):
            path = _level_dir(runs / task, arch, noise) / f"r{k:02d}" / "model.safetensors"
            if path.exists():
                training = read_checkpoint(path, verify=False).metadata.get("training", {})
                recipes.setdefault(noise, set()).add(tuple(training.get(f) for f in RECIPE_FIELDS))
    if len({r for found in recipes.values() for r in found}) <= 1:
        return None
    differ = [
        i for i, _ in enumerate(RECIPE_FIELDS)
        if len({r[i] for found in recipes.values() for r in found}) > 1
    ]  # fmt: skip
    groups: dict[str, list[str]] = {}
    for noise, found in recipes.items():
        described = " / ".join(
            ", ".join(f"{RECIPE_FIELDS[i]} {r[i]}" for i in differ) for r in sorted(found, key=str)
        )
        groups.setdefault(described, []).append(f"{noise:g}")
    return "; ".join(f"noise {', '.join(levels)}: {d}" for d, levels in groups.items())


def noise_table(
    runs: Path, arch: str = "csc", repeats: int = 3
) -> dict[str, dict[float, tuple[float, float, int]]]:
    """task → noise → (mean, SEM, n) of test reward MSE over the first ``repeats`` repeats."""
    table: dict[str, dict[float, tuple[float, float, int]]] = {}
    for task_dir in sorted(p for p in runs.iterdir() if (p / arch).is_dir()):
        rows = {}
        for noise in NOISE_LEVELS:
            sub = _level_dir(task_dir, arch, noise)
            paths = [sub / f"r{k:02d}" / "metrics.json" for k in range(repeats)]
            found = _metric([p for p in paths if p.exists()], "test_reward_mse")
            if found is not None:
                rows[noise] = found
        if len(rows) > 1:
            table[task_dir.name] = rows
    return table


def write_noise_report(runs: Path, docs: Path, command: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = noise_table(runs)
    if not table:
        raise SystemExit(
            f"no label-noise runs under {runs}: run experiments/scripts/label_noise.sh first"
        )
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=110)
    lines = [
        "# Label noise\n",
        f"Produced by `{command}`. CSC Instance Space LSTM; a fraction of the training and "
        "validation labels is permuted among bags (Early et al. 2022, §4.4); the test split is "
        "scored against the oracle. Noise 0 is the main sweep's first repeats (their start 0 "
        "where the recipe trains several starts: every noisy run trains one). Test reward MSE, "
        "mean ± SEM over repeats (n).\n",
        "| task | " + " | ".join(f"noise {n:g}" for n in NOISE_LEVELS) + " |",
        "|---|" + "---|" * len(NOISE_LEVELS),
    ]
    for task, rows in table.items():
        xs = sorted(rows)
        ax.errorbar(
            xs, [rows[x][0] for x in xs], yerr=[rows[x][1] for x in xs], marker="o",
            capsize=3, label=task,
        )  # fmt: skip
        cells = [
            f"{rows[n][0]:.4f} ± {rows[n][1]:.4f} ({rows[n][2]})" if n in rows else "–"
            for n in NOISE_LEVELS
        ]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    notes = [(task, recipe_note(runs, task)) for task in table]
    for task, note in notes:
        if note is not None:
            lines.append(
                f"\n**{task}**: the levels were trained with different recipes ({note}): the "
                "task's recipe changed after its noisy runs were trained, so noise 0 is not "
                "their exact baseline."
            )
    ax.set_xlabel("fraction of labels permuted")
    ax.set_ylabel("test reward MSE")
    ax.set_yscale("log")
    ax.set_title("CSC reward reconstruction under label noise")
    ax.legend()
    fig.tight_layout()
    png = docs / "label_noise.png"
    fig.savefig(png)
    lines.append("\n![reward MSE against label noise](label_noise.png)\n")
    (docs / "label_noise.md").write_text("\n".join(lines) + "\n")
    return png


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs"))
    parser.add_argument("--docs", type=Path, default=Path("docs/paper"))
    args = parser.parse_args()
    command = f"python -m experiments.label_noise --runs {args.runs} --docs {args.docs}"
    print(f"wrote {write_noise_report(args.runs, args.docs, command)}")


if __name__ == "__main__":
    main()
