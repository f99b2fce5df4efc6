"""``spectator evaluate``: gather finished runs into docs/results.md and ship the best ones.

Holds :func:`collect_runs`, :func:`summarise`, :func:`results_markdown`,
:func:`recipes_markdown`, :func:`ship_best` and :func:`readme_summary` (README.md's results
section). Test-split figures are the mean ± SEM over repeats, beside the paper's
(:mod:`training.paper_figures`). Shipped models are, per task and architecture, the repeat
with the lowest *validation* reward MSE, or return MSE where a repeat has no per-step
figure (never chosen on the test split): :func:`selection`.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from models import (
    ARCH_TITLES,
    ARCHITECTURES,
    CheckpointError,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from training.paper_figures import PAPER_MSE

__all__ = [
    "Summary",
    "collect_runs",
    "readme_summary",
    "results_markdown",
    "selection",
    "ship_best",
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


def collect_runs(runs: Path) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Every finished run under ``runs`` (``<task>/<arch>/rNN/metrics.json``)."""
    found: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for path in sorted(runs.glob("*/*/r*/metrics.json")):  # label-noise runs live deeper
        metrics = json.loads(path.read_text())
        metrics["_dir"] = str(path.parent)
        found.setdefault((metrics["task"], metrics["arch"]), []).append(metrics)
    return found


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


#: How the recipe table names a :class:`~training.mil_training.TrainConfig` field.
_FIELD_TITLES = {"max_epochs": "epochs", "restarts": "starts", "batch_size": "batch"}


def recipes_markdown() -> str:
    """The training recipes (training/recipes.py) as a table, so the page says what ran."""
    from training.recipes import BASELINE_OVERRIDES, RECIPES, baseline_recipe

    lines = [
        "| task | lr | batch | epochs (CSC / others) | patience | cosine floor | encoder start "
        "| starts (CSC / others) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, csc in RECIPES.items():
        other = baseline_recipe(task)
        start = (
            "torch default" if csc.encoder_active is None else f"{csc.encoder_active:.0%} active"
        )
        lines.append(
            f"| {TITLES[task]} | {csc.lr:g} | {csc.batch_size} | {csc.max_epochs} / "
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
        "task and architecture in `scripts/train_all.sh`).\n\n"
        "Test-split MSE, **mean ± SEM over our repeats** (bold), then the paper's figure in "
        "brackets and the number of repeats. ✓: at or below the paper's mean (CSC) or its "
        "mean plus one SEM (other architectures); ✗: missed. Return MSE is the mean over "
        "bags; reward MSE is pooled over every step of every test bag. Lunar Lander figures "
        "are on labels ÷100, its reward MSE in units of 1e-5, as in the paper.\n\n"
        "## Toy datasets (seed Table A6)\n\n### Return MSE\n\n"
        + _table(found, TOY_TASKS, "return")
        + "\n### Reward MSE\n\n"
        + _table(found, TOY_TASKS, "reward")
        + "\nThe Instance Space NN has no memory, so on Push and Dial no training takes its "
        "return MSE below that of the best additive predictor `Σ_t f(s_t)`: "
        "[memoryless_fit.md](memoryless_fit.md) fits one by least squares on each repeat's "
        "split (`python -m training.memoryless_fit --runs runs --doc docs/memoryless_fit.md`)."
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
        "Each run's checkpoint records its full "
        "configuration; runs trained since the second session also record the code revision "
        "(`metrics.json`), and use a numpy-drawn dropout mask (`models.FastDropout`, same "
        "rate) where earlier runs used torch's.\n\n" + recipes_markdown()
    )


def readme_summary(found: dict[tuple[str, str], list[dict[str, Any]]], command: str) -> str:
    """The reward-MSE tables of :func:`results_markdown`, for README.md's results section."""
    return (
        "Reward MSE on the test splits, mean ± SEM over our repeats (bold), the paper's "
        "figure in brackets; ✓/✗ against the paper (docs/results.md says how). Toy datasets:"
        "\n\n"
        + _table(found, TOY_TASKS, "reward")
        + "\nRL tasks (Lunar Lander in units of 1e-5):\n\n"
        + _table(found, RL_TASKS, "reward")
        + f"\nFrom `{command}`; return MSE and details in docs/results.md.\n"
    )


def _shipped_versions(folder: Path) -> dict[int, Path]:
    versions = {}
    for path in folder.glob("v*.safetensors"):
        try:
            versions[int(read_checkpoint(path).metadata["version"])] = path
        except (CheckpointError, KeyError, ValueError):
            continue
    return versions


def selection(runs: list[dict[str, Any]]) -> tuple[str, str]:
    """Which validation figure picks the repeat to ship: ``(metric key, how it reads)``.

    What a shipped model serves is per-step rewards, so the repeat whose per-step rewards
    fit the validation split best (``val_reward_mse``, against the task's oracle rewards,
    which every generated dataset carries) is shipped. Where a repeat lacks that figure (a
    dataset of submitted return labels has no per-step rewards) the return fit decides, as
    the paper's selection does. Training never sees per-step rewards either way.
    """
    if runs and all(r.get("val_reward_mse") is not None for r in runs):
        return "val_reward_mse", "lowest validation reward MSE"
    return "val_return_mse", "lowest validation return MSE"


def ship_best(
    found: dict[tuple[str, str], list[dict[str, Any]]], dest: Path
) -> list[tuple[str, Path, dict[str, Any]]]:
    """Publishes each (task, arch)'s best-validation repeat (:func:`selection`) as
    ``dest/<task>-<arch>/vN``.

    N is 1 for a new name; when the best run differs from the one shipped (its
    ``shipped_from`` and weights), N is the shipped version + 1 and the older files are
    removed (the repository keeps one version per model; a running server keeps serving
    sessions pinned to versions it already loaded). Metrics go beside it as ``vN.json``.
    The same run with the same weights keeps its version (only ``vN.json`` is rewritten),
    even where the run's metadata changed, e.g. after an extra start that was not kept.
    """
    shipped = []
    for (task, arch), runs in sorted(found.items()):
        metric, selected_by = selection(runs)
        best = min(runs, key=lambda r: r[metric])
        run_file = Path(best["_dir"]) / "model.safetensors"
        stored = read_checkpoint(run_file)
        folder = dest / f"{task}-{arch}"
        current = _shipped_versions(folder)
        record = {k: v for k, v in best.items() if not k.startswith("_")}
        record.update(
            selected_from_repeats=len(runs),
            selected_by=selected_by,
            run=best["_dir"],
        )
        if current:
            latest = read_checkpoint(current[max(current)])
            if latest.metadata.get("shipped_from") == best["_dir"] and (
                latest.metadata.get("weights_hash") == stored.metadata["content_hash"]
                or latest.tensors == stored.tensors
            ):
                # Already shipped. A run whose bookkeeping changed but not its weights (a
                # second start trained and not kept) keeps its version; its sidecar is
                # brought up to date.
                record.update(version=max(current))
                sidecar = current[max(current)].with_suffix(".json")
                sidecar.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
                continue
        version = max(current, default=0) + 1
        source = load_checkpoint(run_file)  # built only for a model that is shipped
        meta = source.metadata
        target = folder / f"v{version}.safetensors"
        save_checkpoint(
            source.model,
            target,
            task=task,
            version=version,
            training=meta.get("training"),
            seed=meta.get("seed"),
            metrics=meta.get("metrics"),
            extra={"shipped_from": best["_dir"], "weights_hash": meta["content_hash"]},
        )
        for old in current.values():
            if old != target:
                old.unlink()
                old.with_suffix(".json").unlink(missing_ok=True)
        record.update(version=version)
        target.with_suffix(".json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
        shipped.append((f"{task}-{arch}", target, record))
    return shipped
