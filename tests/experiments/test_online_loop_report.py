"""The online-loop study's report (issue 22): its table, reading, relabelling arms and plot,
from a synthetic tree of finished runs and baselines."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from experiments.online_loop.report import page_section, plot_curves, write_report
from experiments.online_loop.study import main


def _run(out: Path, task: str, kind: str, seed: int, final: float, first: int | None) -> None:
    folder = out / task / kind / f"s{seed:02d}"
    folder.mkdir(parents=True)
    changes = [{"version": 1, "transitions": 100, "reward_change": 0.5, "hidden_change": 0.25}]
    summary = {"final_oracle_return": final, "labels": 400, "versions": [1, 2],
               "first_version_at_steps": first, "buffer_changes": changes}  # fmt: skip
    (folder / "summary.json").write_text(json.dumps(summary))
    with (folder / "curve.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["episodes", "env_steps", "labels", "version",
                                          "oracle_return"])  # fmt: skip
        w.writeheader()
        for i in range(5):
            w.writerow({"episodes": 10 * (i + 1), "env_steps": 1000 * (i + 1),
                        "labels": 10 * (i + 1), "version": "" if i < 2 else 1,
                        "oracle_return": final * i / 4})  # fmt: skip


def _baseline(rl: Path, task: str, source: str, finals: list[float]) -> None:
    for seed, final in enumerate(finals):
        folder = rl / task / source / f"s{seed:02d}"
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps({"final_oracle_return": final}))
        with (folder / "episodes.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode", "env_steps", "oracle_return"])
            for e in range(30):
                w.writerow([e, 100 * (e + 1), final])


@pytest.fixture
def tree(tmp_path: Path) -> tuple[Path, Path]:
    out, rl = tmp_path / "runs" / "online_loop", tmp_path / "runs" / "rl"
    _run(out, "key", "return", 0, 80.0, 10_000)
    _run(out, "key", "return", 1, 84.0, 12_000)
    _run(out, "key", "return-no-relabel", 0, 40.0, 10_000)
    _run(out, "charger", "preference", 0, 10.0, None)
    (out / "key" / "return" / "s00" / "by_version.csv").write_text(
        "version,episodes,first_env_steps,paid_share,mean_served_return,mean_oracle_return,pearson\n"
        ",100,100,0.1,0.0,0.2,\n1,100,10100,0.3,2.5,0.5,-0.5\n2,200,20100,0.6,1.0,0.9,0.7\n"
    )
    (out / "offline_paid_share.json").write_text('{"key": 0.5}')
    _baseline(rl, "key", "oracle", [84.0, 86.0])
    _baseline(rl, "key", "csc-http", [79.0])
    _baseline(rl, "charger", "oracle", [40.0])
    return out, rl


def test_the_table_divides_by_the_oracle_agent_and_says_met_or_missed(
    tree: tuple[Path, Path],
) -> None:
    out, rl = tree
    table = write_report(out, rl)
    assert (
        "| key | return | 82.0 ± 2.0 (n=2) | 400 | 85.0 ± 1.0 (n=2) | 79.0 ± 0.0 (n=1) | 0.96 |"
        in table
    )
    rows = {(r["task"], r["kind"]): r for r in json.loads((out / "results.json").read_text())}
    assert rows["charger", "preference"]["fraction_of_oracle"] == pytest.approx(0.25)
    section = page_section(out, rl, "loop-study.png")
    assert "key, return labels: 0.96 of the oracle agent's final return" in section
    assert "**met**" in section and "**missed**" in section
    assert "no target on this task" not in section  # Key and Charger only
    assert "first version at 11,000 steps on average" in section
    assert (
        "| key | return | kept as scored | 1 | 40.0 ± 0.0 (n=1) | 1 | 0.5000 | 0.2500 |" in section
    )
    why = (
        "| key | return | 0.100 of 100 | 0.500 of 300 | 0.500 | 2 | 0.10 (-0.50) | "
        "+2.00 (v1 of s00: 2.50 against 0.50) |"
    )
    assert why in section
    assert "![the loop's oracle return against steps and labels](loop-study.png)" in section


def test_the_cli_rewrites_only_its_section_and_draws_the_plot(tree: tuple[Path, Path]) -> None:
    out, rl = tree
    page = out.parent.parent / "loop.md"
    page.write_text("# Loop\n\nprose\n\n<!-- BEGIN online-loop-study -->\nold\n"
                    "<!-- END online-loop-study -->\n\nmore prose\n")  # fmt: skip
    plot = out.parent.parent / "loop-study.png"
    args = ["report", "--out", str(out), "--rl", str(rl), "--page", str(page), "--plot", str(plot)]
    # (the default --earlier is the repository's runs/online_loop-40k-tol0: not this test's)
    assert main([*args, "--earlier", str(out.parent / "no-earlier")]) == 0
    text = page.read_text()
    assert text.startswith("# Loop\n\nprose\n") and text.endswith("more prose\n")
    assert "\nold\n" not in text and "](loop-study.png)" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_finished_run_draws_nothing(tmp_path: Path) -> None:
    assert not plot_curves(tmp_path / "none", tmp_path / "rl", tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


def test_a_task_without_the_target_gets_no_verdict_and_preference_arms_show(
    tree: tuple[Path, Path],
) -> None:
    out, rl = tree
    _run(out, "timer", "preference", 0, 30.0, 9_000)
    _run(out, "timer", "preference-no-relabel", 0, 10.0, 9_000)
    _baseline(rl, "timer", "oracle", [20.0])
    section = page_section(out, rl, None)
    assert "| timer | preference | relabelled | 1 | 30.0 ± 0.0 (n=1) |" in section
    assert "| timer | preference | kept as scored | 1 | 10.0 ± 0.0 (n=1) |" in section
    assert "- timer, preference-no-relabel" not in section  # arms are not in the reading
    line = next(x for x in section.splitlines() if x.startswith("- timer, preference labels"))
    assert "1.50 of the oracle agent's final return" in line
    assert "no target on this task" in line and "**" not in line.split(";")[0]
