"""Learning curves and final-return tables of finished RL runs, beside the paper's figures.

Holds :data:`PAPER_FINAL`, :func:`collect_runs`, :func:`final_stats`, :func:`plot_task`,
:func:`final_table`, :func:`ratio_table`, :func:`seed_table`, :func:`fell_back`,
:func:`throughput_table`, :func:`verdicts`,
:func:`with_baseline`, :func:`results_section`, :func:`models_table` and :func:`main`
(``python -m experiments.rl.curves``, which with ``--doc docs/paper/rl.md`` rewrites that page's
generated results section).

A run's final oracle return is the mean over its last 50 episodes; a table cell is the mean
± SEM of that over seeds (the paper's measure, derived from the learning curves in the
original repository of Early et al. 2022). A curve is the
median over seeds of each run's oracle return smoothed by a 10-episode running mean, with
the inter-quartile band.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.doc_sections import write_section
from experiments.rl.experiment import FINAL_EPISODES, final_return, is_finished, read_episodes
from spectator import models
from spectator.models.checkpoint_format import CheckpointError, read_checkpoint

__all__ = [
    "PAPER_FINAL",
    "collect_runs",
    "final_stats",
    "final_table",
    "main",
    "models_table",
    "plot_task",
    "ratio_table",
    "results_section",
    "throughput_table",
    "verdicts",
    "with_baseline",
]

#: The paper's final oracle returns (mean ± SEM over 10 runs; SAC on lunar_lander, 800
#: episodes), derived from the learning curves in the original repository of Early et al.
#: 2022. Keys: reward source, then task.
PAPER_FINAL: dict[str, dict[str, tuple[float, float]]] = {
    "oracle": {
        "timer": (33.8, 1.5),
        "moving": (88.5, 1.0),
        "key": (85.7, 0.2),
        "charger": (41.0, 0.2),
        "lunar_lander": (375.0, 17.0),
    },
    "oracle-no-hidden": {
        "timer": (4.7, 0.6),
        "moving": (26.2, 0.3),
        "key": (1.2, 0.3),
        "charger": (0.4, 0.1),
        "lunar_lander": (183.0, 8.0),
    },
    "emb": {
        "timer": (19.5, 4.0),
        "moving": (18.3, 2.1),
        "key": (26.5, 2.4),
        "charger": (10.7, 2.2),
        "lunar_lander": (249.0, 29.0),
    },
    "ins": {
        "timer": (37.0, 4.3),
        "moving": (38.7, 5.9),
        "key": (60.3, 7.5),
        "charger": (12.8, 3.2),
        "lunar_lander": (255.0, 61.0),
    },
    "csc": {
        "timer": (46.0, 0.6),
        "moving": (78.6, 1.9),
        "key": (72.6, 2.3),
        "charger": (33.6, 1.2),
        "lunar_lander": (511.0, 35.0),
    },
}
TASK_ORDER = ("timer", "moving", "key", "charger", "lunar_lander")
SOURCE_ORDER = (
    "oracle",
    "oracle-no-hidden",
    "csc-http",
    "csc-local",
    "csc-hc-http",
    "csc-hc-local",
    "csc-htc-http",
    "csc-htc-local",
    "ins-http",
    "ins-local",
    "emb-http",
    "emb-local",
    "isnn-http",
    "isnn-local",
)
SOURCE_LABELS = {
    "oracle": "oracle + hidden state",
    "oracle-no-hidden": "oracle, no hidden state",
    "csc": "CSC Instance LSTM",
    "ins": "Instance LSTM",
    "emb": "Embedding LSTM",
    "isnn": "Instance Space NN",
}
COLOURS = {
    "oracle": "black",
    "oracle-no-hidden": "tab:gray",
    "csc": "tab:red",
    "ins": "tab:blue",
    "emb": "tab:green",
    "isnn": "tab:purple",
}
SMOOTHING = 10
#: The shipped checkpoints, where runs served from models/checkpoints find their metrics.
SHIPPED_MODELS = Path(models.__file__).parent / "checkpoints"

#: (task, source) -> one array of per-episode oracle returns per finished run (seed order).
Runs = dict[tuple[str, str], list[NDArray[np.float64]]]


def _reward_of(source: str) -> str:
    """``csc-http``, ``csc-hc-http`` and ``csc-htc-http`` → ``csc``; an oracle source is itself."""
    if not source.endswith(("-http", "-local")):
        return source
    return source.split("-", 1)[0]


def _observed(source: str) -> str:
    """What a learnt source appended: ``h``, ``hc`` or ``htc`` (from its name)."""
    parts = source.split("-")
    return parts[1] if len(parts) == 3 else "h"


#: How the curves and tables name what a learnt source appended.
OBSERVED_LABELS = {"h": "h", "hc": "h and c", "htc": "h and tanh(c)"}
OBSERVED_COLOURS = {"hc": "tab:orange", "htc": "tab:brown"}


def _label(source: str) -> str:
    reward = _reward_of(source)
    label = SOURCE_LABELS.get(reward, reward)
    if reward == source:
        return label
    seen = OBSERVED_LABELS[_observed(source)]
    return f"{label}, {seen} ({source.rsplit('-', 1)[1]})"


def _colour(source: str) -> str | None:
    return OBSERVED_COLOURS.get(_observed(source), COLOURS.get(_reward_of(source)))


def collect_runs(out: Path) -> Runs:
    """Every finished run under ``out`` (``<out>/<task>/<source>/sNN``), by task and source."""
    runs: Runs = {}
    for summary in sorted(out.glob("*/*/s*/summary.json")):
        directory = summary.parent
        if not is_finished(directory):
            continue
        task, source = directory.parent.parent.name, directory.parent.name
        returns = np.array([e.oracle_return for e in read_episodes(directory)])
        runs.setdefault((task, source), []).append(returns)
    return runs


def with_baseline(runs: Runs, baseline: Runs, source: str = "oracle") -> Runs:
    """``runs`` with ``baseline``'s ``source`` runs added for each of its tasks that lacks them."""
    tasks = {t for t, _ in runs}
    added = {(t, s): r for (t, s), r in baseline.items() if s == source and t in tasks}
    return {**added, **runs}


def final_stats(returns: Sequence[NDArray[np.float64]]) -> tuple[float, float, int]:
    """Mean, SEM (0 for one run) and count of the runs' final oracle returns."""
    finals = np.array([final_return(list(r)) for r in returns])
    sem = float(finals.std(ddof=1) / np.sqrt(len(finals))) if len(finals) > 1 else 0.0
    return float(finals.mean()), sem, len(finals)


def _smooth(returns: NDArray[np.float64], window: int = SMOOTHING) -> NDArray[np.float64]:
    cumulative = np.cumsum(np.insert(returns, 0, 0.0))
    counts = np.minimum(np.arange(1, len(returns) + 1), window)
    start = np.arange(len(returns)) + 1 - counts
    smoothed: NDArray[np.float64] = (cumulative[1:] - cumulative[start]) / counts
    return smoothed


def plot_task(task: str, runs: Runs, path: Path) -> Path:
    """One PNG of the task's learning curves: median and IQR over seeds, per reward source."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=100)
    for source in sorted((s for t, s in runs if t == task), key=_source_rank):
        curves = runs[(task, source)]
        length = min(len(c) for c in curves)
        smoothed = np.stack([_smooth(c[:length]) for c in curves])  # (seeds, episodes)
        q25, median, q75 = np.percentile(smoothed, [25, 50, 75], axis=0)
        episodes = np.arange(1, length + 1)
        colour = _colour(source)
        style = "--" if source.endswith("-local") else "-"
        ax.plot(
            episodes,
            median,
            style,
            color=colour,
            lw=1.4,
            label=f"{_label(source)}, n={len(curves)}",
        )
        ax.fill_between(episodes, q25, q75, color=colour, alpha=0.2, lw=0)
        paper = PAPER_FINAL.get(_reward_of(source), {}).get(task)
        if paper is not None:  # the paper's final return (mean ± SEM), just right of the end
            ax.errorbar(length * 1.03, paper[0], yerr=paper[1], fmt="o", ms=3, color=colour)
    ax.set_title(f"{task}: oracle return (median, IQR over seeds; dots: paper)", fontsize=9)
    ax.set_xlabel("episode")
    ax.set_ylabel("oracle return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _source_rank(source: str) -> int:
    return SOURCE_ORDER.index(source) if source in SOURCE_ORDER else len(SOURCE_ORDER)


def final_table(runs: Runs) -> str:
    """A markdown table: ours (mean ± SEM, n) and the paper's, per source and task."""
    tasks = [t for t in TASK_ORDER if any(t == task for task, _ in runs)]
    sources = sorted({s for _, s in runs}, key=_source_rank)
    header = "| reward source | " + " | ".join(f"{t} (ours) | {t} (paper)" for t in tasks) + " |"
    lines = [header, "|---" * (1 + 2 * len(tasks)) + "|"]
    for source in sources:
        cells = [_label(source)]
        for task in tasks:
            if (task, source) in runs:
                mean, sem, n = final_stats(runs[(task, source)])
                cells.append(f"{mean:.1f} ± {sem:.1f} (n={n})")
            else:
                cells.append("–")
            paper = PAPER_FINAL.get(_reward_of(source), {}).get(task)
            cells.append(f"{paper[0]:.1f} ± {paper[1]:.1f}" if paper else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: A seed whose final return is below this share of the baseline's mean has collapsed.
COLLAPSED_SHARE = 0.25
#: :func:`fell_back`: a seed has learnt once a window's mean reaches this share of the
#: baseline's final mean; windows are this many episodes.
LEARNT_SHARE = 0.6
FALL_WINDOW = 25


#: The column of :func:`fell_back` counts.
FELL_BACK_HEADER = (
    f"seeds that fell back after learning ({FALL_WINDOW}-episode means: from "
    f"{LEARNT_SHARE:.2f} of the oracle agent's mean to below {COLLAPSED_SHARE:.2f})"
)


def fell_back(returns: Sequence[float] | NDArray[np.float64], baseline_mean: float) -> bool:
    """Whether a run, after it had learnt, fell back: some mean of ``returns`` over
    :data:`FALL_WINDOW` consecutive episodes (windows 0–24, 25–49, …) reached
    :data:`LEARNT_SHARE` of ``baseline_mean`` and a later one dropped below
    :data:`COLLAPSED_SHARE` of it, whether or not the run recovered by its end."""
    learnt = False
    for start in range(0, len(returns) - FALL_WINDOW + 1, FALL_WINDOW):
        window = float(np.mean(returns[start : start + FALL_WINDOW]))
        if window >= LEARNT_SHARE * baseline_mean:
            learnt = True
        elif learnt and window < COLLAPSED_SHARE * baseline_mean:
            return True
    return False


def seed_table(runs: Runs, baseline: str = "oracle", min_seeds: int = 5) -> str:
    """Each seed's final oracle return, for the (task, source) cells with ``min_seeds`` or
    more runs, how many seeds ended below :data:`COLLAPSED_SHARE` of ``baseline``'s
    mean (an agent that stopped reaching the goal), and how many :func:`fell_back` at some
    point (recovered or not): a mean over seeds hides whether a source is uniformly worse
    or fails on a few seeds."""
    lines = [
        f"| task | reward source | final oracle return per seed | seeds below "
        f"{COLLAPSED_SHARE:.2f} of the oracle agent's mean | {FELL_BACK_HEADER} |",
        "|---|---|---|---|---|",
    ]
    means = {t: final_stats(r)[0] for (t, s), r in runs.items() if s == baseline}
    for task, source in _ordered(runs):
        returns = runs[(task, source)]
        if len(returns) < min_seeds or task not in means:
            continue
        finals = [final_return(list(r)) for r in returns]
        collapsed = sum(f < COLLAPSED_SHARE * means[task] for f in finals)
        fell = sum(fell_back(r, means[task]) for r in returns)
        lines.append(
            f"| {task} | {_label(source)} | {', '.join(f'{f:.1f}' for f in finals)} | "
            f"{collapsed} of {len(finals)} | {fell} of {len(finals)} |"
        )
    return "\n".join(lines) if len(lines) > 2 else ""


def _ordered(runs: Runs) -> list[tuple[str, str]]:
    """The (task, source) cells of ``runs`` in table order."""
    tasks = {t: i for i, t in enumerate(TASK_ORDER)}
    return sorted(runs, key=lambda k: (tasks.get(k[0], len(tasks)), _source_rank(k[1]), k[1]))


def ratio_table(runs: Runs, baseline: str = "oracle") -> str:
    """A markdown table of each source's final return over ``baseline``'s, per task."""
    tasks = [t for t in TASK_ORDER if (t, baseline) in runs]
    sources = sorted({s for _, s in runs if s != baseline}, key=_source_rank)
    lines = ["| reward source | " + " | ".join(tasks) + " |", "|---" * (1 + len(tasks)) + "|"]
    for source in sources:
        cells = [f"{_label(source)} / {_label(baseline)}"]
        for task in tasks:
            if (task, source) not in runs:
                cells.append("–")
                continue
            ours = final_stats(runs[(task, source)])[0] / final_stats(runs[(task, baseline)])[0]
            cells.append(f"{ours:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    paper = [f"{PAPER_FINAL['csc'][t][0] / PAPER_FINAL['oracle'][t][0]:.2f}" for t in tasks]
    lines.append("| paper: CSC / oracle + hidden state | " + " | ".join(paper) + " |")
    return "\n".join(lines)


def throughput_table(out: Path) -> str:
    """Median (min–max) env-steps/s of the finished runs under ``out``, per source and task."""
    rates: dict[tuple[str, str], list[float]] = {}
    for path in sorted(out.glob("*/*/s*/summary.json")):
        summary = json.loads(path.read_text())
        if summary.get("env_steps_per_s") is None:
            continue
        key = (path.parent.parent.parent.name, path.parent.parent.name)
        rates.setdefault(key, []).append(float(summary["env_steps_per_s"]))
    tasks = [t for t in TASK_ORDER if any(t == task for task, _ in rates)]
    sources = sorted({s for _, s in rates}, key=_source_rank)
    lines = ["| reward source | " + " | ".join(tasks) + " |", "|---" * (1 + len(tasks)) + "|"]
    for source in sources:
        cells = [_label(source)]
        for task in tasks:
            r = rates.get((task, source))
            cells.append(f"{np.median(r):.0f} ({min(r):.0f}–{max(r):.0f})" if r else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: Issue 6: the CSC agent's final oracle return must reach this share of the oracle agent's.
TARGET_SHARE = 0.90


def verdicts(
    runs: Runs,
    learnt: Sequence[str] = ("csc-http", "csc-hc-http", "csc-htc-http"),
    baseline: str = "oracle",
) -> str:
    """One generated line per task: each learnt reward's share of ``baseline``'s final
    return against :data:`TARGET_SHARE`, and the no-hidden-state agent's share."""
    lines = []
    for task in [t for t in TASK_ORDER if (t, baseline) in runs]:
        base = final_stats(runs[(task, baseline)])[0]
        parts = [f"- **{task}**:"]
        for source in learnt:
            if (task, source) not in runs:
                continue
            share = final_stats(runs[(task, source)])[0] / base
            verdict = "met" if share >= TARGET_SHARE else "missed"
            parts.append(
                f"{_label(source)} reaches {share:.2f} of the oracle agent's final return "
                f"(target {TARGET_SHARE:.2f}: {verdict})"
            )
        if (task, "oracle-no-hidden") in runs:
            share = final_stats(runs[(task, "oracle-no-hidden")])[0] / base
            parts.append(f"without the hidden state the oracle agent reaches {share:.2f}")
        if len(parts) > 1:
            lines.append(f"{parts[0]} {'; '.join(parts[1:])}.")
    return "\n".join(lines)


def models_table(out: Path, models: Sequence[Path] | None = None) -> str:
    """The learnt-reward checkpoints behind the finished runs under ``out``: name, version,
    content hash and the test metrics of the checkpoint with that hash in ``models``
    (default: the sweep's copy ``<out>/served-models`` and the shipped ``models/checkpoints``;
    the hash decides, so a re-shipped version of the same number is never mistaken)."""
    model_dirs = models if models is not None else (out / "served-models", SHIPPED_MODELS)
    seen: dict[tuple[str, int, str], int] = {}
    for path in sorted(out.glob("*/*/s*/summary.json")):
        summary = json.loads(path.read_text())
        if "model" in summary:
            key = (summary["model"], int(summary["model_version"]), summary["content_hash"])
            seen[key] = seen.get(key, 0) + 1
    lines = [
        "| model | content hash (prefix) | runs | test reward MSE | test return MSE | run |",
        "|---|---|---|---|---|---|",
    ]
    for (name, version, digest), count in sorted(seen.items()):
        meta = _checkpoint_metrics(model_dirs, name, version, digest)
        label = f"{name} v{version}"
        if "shipped_version" in meta:
            label = f"{name} v{meta['shipped_version']}'s weights (its run's own file)"
        reward = f"{meta['test_reward_mse']:.3g}" if "test_reward_mse" in meta else "–"
        ret = f"{meta['test_return_mse']:.3g}" if "test_return_mse" in meta else "–"
        lines.append(
            f"| {label} | `{digest[:15]}` | {count} | {reward} | {ret} | {meta.get('run', '–')} |"
        )
    return "\n".join(lines)


def _checkpoint_metrics(
    model_dirs: Sequence[Path], name: str, version: int, digest: str
) -> dict[str, Any]:
    """``<dir>/<name>/v<version>.json`` of the first directory whose checkpoint has
    ``digest``. Failing that, the sidecar of a shipped version made from a run's file with
    that digest (a run given ``--checkpoint runs/.../model.safetensors``: shipping records
    the file's hash as ``weights_hash``), with ``shipped_version`` added; empty where none."""
    for directory in model_dirs:
        checkpoint = directory / name / f"v{version}.safetensors"
        if _metadata(checkpoint).get("content_hash") == digest:
            return dict(json.loads(checkpoint.with_suffix(".json").read_text()))
    for directory in model_dirs:
        for checkpoint in sorted((directory / name).glob("v*.safetensors")):
            meta = _metadata(checkpoint)
            if meta.get("weights_hash") == digest:
                sidecar = json.loads(checkpoint.with_suffix(".json").read_text())
                return {**sidecar, "shipped_version": meta.get("version")}
    return {}


def _metadata(checkpoint: Path) -> dict[str, Any]:
    """A checkpoint's metadata where it has a sidecar ``.json`` beside it; else empty."""
    if not (checkpoint.exists() and checkpoint.with_suffix(".json").exists()):
        return {}
    try:
        return dict(read_checkpoint(checkpoint, verify=False).metadata)
    except CheckpointError:
        return {}


def results_section(runs: Runs, out: Path) -> str:
    """The generated results of ``docs/paper/rl.md``: tables, verdicts and env-steps/s."""
    seeds = sorted({len(r) for r in runs.values()})
    per_seed = seed_table(runs)
    return "\n\n".join(
        part
        for part in [
            f"Final oracle return: each run's mean oracle return over its last "
            f"{FINAL_EPISODES} episodes, then mean ± SEM over seeds (the paper's measure; the "
            f"paper ran 10 seeds; here {seeds[0]}–{seeds[-1]} per cell, n in the "
            "table).",
            final_table(runs),
            "Each source's final return over the oracle agent's (the paper's ratio below):",
            ratio_table(runs),
            verdicts(runs),
            *(["Per seed, where a cell has 5 or more (seed order):", per_seed] if per_seed else []),
            "The learnt rewards came from these checkpoints (hashes from each run's "
            "`summary.json`):",
            models_table(out),
            "Env-steps/s of each run, median (min–max) over seeds, one torch thread, on a "
            "machine shared with the training sweep (benchmarks/client_throughput.py measures "
            "HTTP against local rewards properly; docs/benchmarks.md):",
            throughput_table(out),
        ]
        if part
    )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.rl.curves",
        description=f"Learning-curve PNGs and the table of final oracle returns (mean of the "
        f"last {FINAL_EPISODES} episodes; mean ± SEM over seeds) of finished RL runs.",
    )
    parser.add_argument("--runs", type=Path, default=Path("runs/rl"), help="runs/rl by default")
    parser.add_argument(
        "--out", type=Path, default=Path("docs/paper"), help="where rl-<task>.png go"
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    parser.add_argument(
        "--doc",
        type=Path,
        default=None,
        help="also replace the rl-results section of this markdown file (docs/paper/rl.md)",
    )
    parser.add_argument(
        "--readme",
        type=Path,
        default=None,
        help="also replace the rl-summary section (the final-return table) of README.md",
    )
    parser.add_argument(
        "--baseline-runs",
        type=Path,
        default=None,
        help="take the oracle agent's runs from here where --runs has none (to compare a "
        "variant kept in its own --out, e.g. runs/rl-normobs, against runs/rl's oracle agent)",
    )
    parser.add_argument(
        "--section",
        default="rl-results",
        help="the section of --doc to replace (default rl-results)",
    )
    args = parser.parse_args(argv)
    runs = collect_runs(args.runs)
    if not runs:
        parser.error(f"no finished runs under {args.runs}: run `python -m experiments.rl` first")
    if args.baseline_runs is not None:
        runs = with_baseline(runs, collect_runs(args.baseline_runs))
    for task in sorted({t for t, _ in runs}, key=TASK_ORDER.index):
        print(f"wrote {plot_task(task, runs, args.out / f'rl-{task}.png')}")
    section = results_section(runs, args.runs)
    print(section)
    if args.doc is not None:
        write_section(args.doc, args.section, section)
        print(f"wrote the {args.section} section of {args.doc}")
    if args.readme is not None:
        command = (
            "python -m experiments.rl.curves --runs runs/rl --out docs/paper --doc docs/paper/rl.md"
        )
        summary = f"{final_table(runs)}\n\nFrom `{command} --readme README.md`."
        write_section(args.readme, "rl-summary", summary)
        print(f"wrote the rl-summary section of {args.readme}")
    if args.json is not None:
        table = {
            f"{t}/{s}": dict(zip(("mean", "sem", "n"), final_stats(r), strict=True))
            for (t, s), r in runs.items()
        }
        args.json.write_text(json.dumps(table, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
