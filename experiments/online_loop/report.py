"""The online-loop study's table: each task and label form against the baselines.

``python -m experiments.online_loop report`` writes ``runs/online_loop/results.json`` and
``results.csv`` and prints a markdown table: the loop's final oracle return (mean ± SEM
over seeds, the last 50 episodes of each) with the labels it used, beside the oracle agent
with its hidden state and the offline pipeline (CSC from 5,000 random bags, served), both
from the RL sweep's runs (``runs/rl/<task>/<source>/sNN/summary.json``), and the loop's
return as a fraction of the oracle agent's (the issue's target: 0.9 with at most 1,000
labels).

``report --page docs/guide/loop.md --plot docs/guide/loop-study.png`` also rewrites the page's
``online-loop-study`` section (the table, the reading of it, the relabelling arms) and draws
the curves: the loop's oracle return against environment steps beside the baselines' own
curves, and against the labels used by then.
"""

from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path
from typing import Any

__all__ = ["page_section", "plot_curves", "write_report"]

TASKS = ("key", "charger", "timer")
TARGET = 0.9
#: The tasks the issue sets that target on (Timer's oracle agent is a weak reference).
TARGET_TASKS = ("key", "charger")
BIN = 10


def _mean_sem(values: list[float]) -> tuple[float | None, float | None, int]:
    if not values:
        return None, None, 0
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else 0.0
    return statistics.fmean(values), sem, len(values)


def _baseline(rl: Path, task: str, source: str) -> list[float]:
    found = sorted((rl / task / source).glob("s*/summary.json"))
    return [float(json.loads(p.read_text())["final_oracle_return"]) for p in found]


def _shown(mean: float | None, sem: float | None, n: int) -> str:
    return "–" if mean is None else f"{mean:.1f} ± {sem:.1f} (n={n})"


def write_report(out: Path, rl: Path) -> str:
    rows: list[dict[str, Any]] = []
    for task_dir in sorted(p for p in out.iterdir() if p.is_dir()) if out.is_dir() else []:
        task = task_dir.name
        oracle = _mean_sem(_baseline(rl, task, "oracle"))
        offline = _mean_sem(_baseline(rl, task, "csc-http"))
        for kind_dir in sorted(p for p in task_dir.iterdir() if p.is_dir()):
            runs = [json.loads(p.read_text()) for p in sorted(kind_dir.glob("s*/summary.json"))]
            if not runs:
                continue
            loop = _mean_sem([r["final_oracle_return"] for r in runs])
            labels = _mean_sem([float(r["labels"]) for r in runs])
            fraction = None if loop[0] is None or not oracle[0] else loop[0] / oracle[0]
            rows.append(
                {
                    "task": task,
                    "kind": kind_dir.name,
                    "seeds": loop[2],
                    "loop_return": loop[0],
                    "loop_sem": loop[1],
                    "labels": labels[0],
                    "oracle_return": oracle[0],
                    "oracle_sem": oracle[1],
                    "oracle_seeds": oracle[2],
                    "offline_return": offline[0],
                    "offline_sem": offline[1],
                    "offline_seeds": offline[2],
                    "fraction_of_oracle": fraction,
                }
            )
    if out.is_dir():
        (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
        with (out / "results.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["task"])
            writer.writeheader()
            writer.writerows(rows)
    lines = [
        "| task | label form | loop, final oracle return | labels used | oracle agent + hidden "
        "state | offline CSC (5,000 bags) | loop ÷ oracle |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "–" if r["fraction_of_oracle"] is None else f"{r['fraction_of_oracle']:.2f}"
        lines.append(
            f"| {r['task']} | {r['kind']} | {_shown(r['loop_return'], r['loop_sem'], r['seeds'])} "
            f"| {r['labels']:.0f} | "
            f"{_shown(r['oracle_return'], r['oracle_sem'], r['oracle_seeds'])} | "
            f"{_shown(r['offline_return'], r['offline_sem'], r['offline_seeds'])} | {ratio} |"
        )
    return "\n".join(lines)


def _curve_rows(folder: Path) -> list[dict[str, float]]:
    path = folder / "curve.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) if v not in ("", "None") else float("nan") for k, v in r.items()}
                for r in csv.DictReader(f)]  # fmt: skip


def _baseline_curve(rl: Path, task: str, source: str) -> tuple[list[float], list[float]]:
    """The RL sweep's runs of ``source`` binned per BIN episodes, mean over seeds."""
    per_seed = []
    for path in sorted((rl / task / source).glob("s*/episodes.csv")):
        with path.open() as f:
            rows = list(csv.DictReader(f))
        bins = [rows[i : i + BIN] for i in range(0, len(rows) - BIN + 1, BIN)]
        per_seed.append(
            [(float(b[-1]["env_steps"]), statistics.fmean(float(r["oracle_return"]) for r in b))
             for b in bins]
        )  # fmt: skip
    if not per_seed:
        return [], []
    n = min(len(s) for s in per_seed)
    steps = [per_seed[0][i][0] for i in range(n)]
    return steps, [statistics.fmean(s[i][1] for s in per_seed) for i in range(n)]


def _loop_curves(out: Path, task: str, kind: str) -> list[list[dict[str, float]]]:
    return [c for d in sorted((out / task / kind).glob("s*")) if (c := _curve_rows(d))]


def _mean_series(curves: list[list[dict[str, float]]], x: str) -> tuple[list[float], list[float]]:
    n = min(len(c) for c in curves)
    xs = [statistics.fmean(c[i][x] for c in curves) for i in range(n)]
    return xs, [statistics.fmean(c[i]["oracle_return"] for c in curves) for i in range(n)]


def plot_curves(out: Path, rl: Path, path: Path) -> bool:
    """The study's figure (module docstring); False when no run has finished."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in TASKS if any(_loop_curves(out, t, k) for k in KINDS_SHOWN)]
    if not tasks:
        return False
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.0 * len(tasks), 6.0), squeeze=False)
    colours = {"return": "tab:blue", "preference": "tab:orange",
               "return-no-relabel": "tab:green", "preference-no-relabel": "tab:purple"}  # fmt: skip
    for col, task in enumerate(tasks):
        top, bottom = axes[0][col], axes[1][col]
        for source, label, style in (("oracle", "oracle agent + h", "k-"),
                                     ("csc-http", "offline CSC (5,000 bags)", "k:")):  # fmt: skip
            steps, returns = _baseline_curve(rl, task, source)
            if steps:
                top.plot(steps, returns, style, lw=1, label=label)
            final = _mean_sem(_baseline(rl, task, source))[0]
            if final is not None:
                bottom.axhline(final, color="k", ls=style[1:], lw=1, label=label)
        oracle_final = _mean_sem(_baseline(rl, task, "oracle"))[0]
        if oracle_final is not None:
            bottom.axhline(TARGET * oracle_final, color="tab:red", ls="--", lw=0.8,
                           label=f"{TARGET} × oracle agent")  # fmt: skip
        for kind in KINDS_SHOWN:
            curves = _loop_curves(out, task, kind)
            if not curves:
                continue
            name = f"loop, {kind} labels (n={len(curves)})"
            for c in curves:
                top.plot([r["env_steps"] for r in c], [r["oracle_return"] for r in c],
                         color=colours[kind], lw=0.5, alpha=0.3)  # fmt: skip
            top.plot(*_mean_series(curves, "env_steps"), color=colours[kind], lw=1.5, label=name)
            bottom.plot(*_mean_series(curves, "labels"), color=colours[kind], lw=1.5, label=name)
        top.set_title(task, fontsize=10)
        top.set_xlabel("environment steps")
        bottom.set_xlabel("labels used")
        for ax in (top, bottom):
            ax.set_ylabel(f"oracle return (mean of {BIN} episodes)")
            ax.grid(alpha=0.3)
        if col == 0:
            top.legend(fontsize=7)
            bottom.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


KINDS_SHOWN = ("return", "preference", "return-no-relabel", "preference-no-relabel")


def _runs(out: Path, task: str, kind: str) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((out / task / kind).glob("s*/summary.json"))]


def _peak(out: Path, task: str, kind: str, oracle: float) -> str:
    """' Best stretch: …' the highest 10-episode mean of any seed and what came after it."""
    best = None
    for folder in sorted((out / task / kind).glob("s*")):
        rows = _curve_rows(folder)
        if rows:
            i = max(range(len(rows)), key=lambda k: rows[k]["oracle_return"])
            if best is None or rows[i]["oracle_return"] > best[0]:
                best = (rows[i]["oracle_return"], folder.name, rows[i], rows[-1])
    if best is None or not oracle:
        return ""
    value, seed, at, last = best
    return (
        f" Best stretch of any seed: {value:.1f} ({value / oracle:.2f} of the oracle agent's) "
        f"over episodes {at['episodes'] - BIN + 1:.0f}–{at['episodes']:.0f} of {seed}, with "
        f"{at['labels']:.0f} labels, on v{at['version']:.0f}; its last 10 episodes: "
        f"{last['oracle_return']:.1f} on v{last['version']:.0f}."
    )


def _fmean(values: list[float]) -> float:
    return statistics.fmean(values) if values else float("nan")


def _relabel_lines(out: Path) -> list[str]:
    lines: list[str] = []
    for task in TASKS:
        for kind in ("return", "preference"):
            arms = {arm: _runs(out, task, arm) for arm in (kind, f"{kind}-no-relabel")}
            if not arms[f"{kind}-no-relabel"]:
                continue
            if not lines:
                lines = [
                    "| task | label form | replay buffer at a new version | seeds | final oracle "
                    "return | versions landed | mean \\|r_old − r_new\\| | "
                    "mean \\|h_old − h_new\\| |",
                    "|---|---|---|---|---|---|---|---|",
                ]
            for arm, runs in arms.items():
                changes = [
                    c for r in runs for c in r["buffer_changes"] if c["reward_change"] is not None
                ]
                hidden = [c["hidden_change"] for c in changes if c["hidden_change"] is not None]
                final = _mean_sem([r["final_oracle_return"] for r in runs])
                rewards = _fmean([c["reward_change"] for c in changes])
                lines.append(
                    f"| {task} | {kind} | {'relabelled' if arm == kind else 'kept as scored'} | "
                    f"{len(runs)} | {_shown(*final)} | {len(changes)} | {rewards:.4f} | "
                    f"{_fmean(hidden):.4f} |"
                )
    return lines


def _retrain_lines(out: Path) -> list[str]:
    """Per run: each retrain's labels and outcome, the gate's two figures where it refused."""
    lines = []
    for path in sorted(out.glob("*/*/s*/retrains.json")):
        task, kind, seed = path.parent.relative_to(out).parts
        shown = []
        for r in json.loads(path.read_text()):
            gate = r.get("gate") or {}
            figures = ""
            if r["status"] == "refused" and gate.get("current") is not None:
                figures = (
                    f" ({gate['candidate']:.3g} against the served version's {gate['current']:.3g})"
                )
            shown.append(f"{r['labels']}: {r['status']}{figures}")
        lines.append(f"- {task}, {kind}, {seed}: " + "; ".join(shown) + ".")
    return lines


def _by_version(out: Path, task: str, kind: str) -> list[tuple[str, dict[str, str]]]:
    rows = []
    for path in sorted((out / task / kind).glob("s*/by_version.csv")):
        with path.open() as f:
            rows += [(path.parent.name, r) for r in csv.DictReader(f)]
    return rows


def offline_paid_share(task: str, cache: Path) -> float | None:
    """The share of the offline pipeline's bags the oracle pays anything for: a 5,000-bag draw
    of the generator `spectator data generate` uses (seed 0), kept in ``cache`` (JSON)."""
    known = json.loads(cache.read_text()) if cache.exists() else {}
    if task not in known:
        import numpy as np

        from spectator.training.datasets.nav_generation import generate_nav_bags

        bags = generate_nav_bags(task, 5000, np.random.default_rng(0))
        known[task] = round(float(np.mean(np.asarray(bags.rewards).sum(axis=1) > 0)), 4)
        cache.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")
    return float(known[task])


def _why_lines(out: Path) -> list[str]:
    """Per task and form, pooled over seeds: what the labelled episodes held, and whether the
    agent's episodes paid where the model said they did."""
    lines: list[str] = []
    for task in TASKS:
        for kind in ("return", "preference"):
            rows = _by_version(out, task, kind)
            if not rows:
                continue
            if not lines:
                lines = [
                    "| task | label form | paid share, episodes before v1 | paid share, "
                    "episodes on a version | paid share, offline bags | versions | served ~ "
                    "oracle return per version, Pearson median (lowest) | widest mean served − "
                    "oracle return |",
                    "|---|---|---|---|---|---|---|---|",
                ]
            cold = [r for _, r in rows if r["version"] == ""]
            on = [(seed, r) for seed, r in rows if r["version"] != ""]

            def share(chosen: list[dict[str, str]]) -> str:
                n = sum(int(r["episodes"]) for r in chosen)
                paid = sum(float(r["paid_share"]) * int(r["episodes"]) for r in chosen)
                return "–" if not n else f"{paid / n:.3f} of {n:,}"

            pearsons = sorted(float(r["pearson"]) for _, r in on if r["pearson"] != "")
            gaps = [
                (float(r["mean_served_return"]) - float(r["mean_oracle_return"]), seed, r)
                for seed, r in on
            ]
            gap, seed, at = max(gaps, key=lambda g: g[0]) if gaps else (float("nan"), "", {})
            corr = (
                "–" if not pearsons
                else f"{statistics.median(pearsons):.2f} ({pearsons[0]:.2f})"
            )  # fmt: skip
            widest = "– (a preference model serves log-odds)"
            if gaps and kind == "return":
                served, oracle = float(at["mean_served_return"]), float(at["mean_oracle_return"])
                widest = (
                    f"{gap:+.2f} (v{at['version']} of {seed}: {served:.2f} against {oracle:.2f})"
                )
            offline = offline_paid_share(task, out / "offline_paid_share.json")
            lines.append(
                f"| {task} | {kind} | {share(cold)} | {share([r for _, r in on])} | "
                f"{'–' if offline is None else f'{offline:.3f}'} | {len(on)} | {corr} | {widest} |"
            )
    return lines


def page_section(
    out: Path, rl: Path, plot: str | None, earlier: Path | None = None, earlier_about: str = ""
) -> str:
    """The page's generated section: the table, a computed reading, the relabelling arms."""
    table = write_report(out, rl)
    rows = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else []
    reading = []
    for r in rows:
        if r["kind"].endswith("-no-relabel") or r["fraction_of_oracle"] is None:
            continue
        runs = _runs(out, r["task"], r["kind"])
        firsts = [
            x["first_version_at_steps"] for x in runs if x["first_version_at_steps"] is not None
        ]
        verdict = "met" if r["fraction_of_oracle"] >= TARGET and r["labels"] <= 1000 else "missed"
        target = f"target {TARGET} with at most 1,000: **{verdict}**"
        if r["task"] not in TARGET_TASKS:
            target = "no target on this task: the issue sets it on Key and Charger"
        offline = ""
        if r["offline_return"] is not None:
            share = r["offline_return"] / r["oracle_return"]
            offline = f"; the offline pipeline's agent reached {share:.2f}"
        reading.append(
            f"- {r['task']}, {r['kind']} labels: {r['fraction_of_oracle']:.2f} of the oracle "
            f"agent's final return with {r['labels']:.0f} labels on average ({target})"
            f"{offline}; first version at "
            f"{_fmean(firsts):,.0f} steps on average, "
            f"{statistics.fmean(len(x['versions']) for x in runs):.1f} versions a run."
            + _peak(out, r["task"], r["kind"], r["oracle_return"])
        )
    parts = [
        "Final oracle return: mean ± SEM over seeds of each run's last 50 episodes. "
        "The baselines are the RL sweep's agents (docs/paper/rl.md), 40,000 steps each.",
        "",
        table,
        "",
        *reading,
    ]
    relabel = _relabel_lines(out)
    if relabel:
        parts += [
            "",
            "The replay buffer when a version lands (`python -m experiments.online_loop."
            "relabel_effect --task T --kind K`, the same seeds and episode ids in both arms; "
            "how far the buffer's rewards and appended h were from the new version's, over "
            "every landing; a preference model's rewards are log-odds, not the oracle's "
            "scale):",
            "",
            *relabel,
        ]
    why = _why_lines(out)
    if why:
        parts += [
            "",
            "What the labelled episodes held (`by_version.csv` of each run, pooled over seeds): "
            "the share of episodes the oracle paid anything for, before the first version "
            "(random actions) and on the versions served, beside the offline pipeline's "
            "class-balanced bags (a 5,000-bag draw of the same generator); and, per version "
            "served, how its served returns went with the oracle's over the episodes it scored:",
            "",
            *why,
        ]
    retrain = _retrain_lines(out)
    if retrain:
        metric = "test return MSE, lower is better; order accuracy for preferences, higher"
        parts += ["", f"Each retrain (labels: outcome; where refused, the gate's {metric}):", ""]
        parts += retrain
    if plot:
        parts += ["", f"![the loop's oracle return against steps and labels]({plot})"]
    if earlier is not None and earlier.is_dir():
        parts += ["", earlier_about, "", write_report(earlier, rl), "", *_retrain_lines(earlier)]
    return "\n".join(parts)
