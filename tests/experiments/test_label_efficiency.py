"""The label-efficiency study (issue 21): its labellers, one tiny run of each strategy, resume,
and the page it writes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from experiments.label_efficiency.labellers import (
    PreferenceLabeller,
    RatingLabeller,
    ReturnLabeller,
)
from experiments.label_efficiency.report import load_runs, return_target, write_report
from experiments.label_efficiency.study import result_path, run
from experiments.label_efficiency.variants import input_features, run_rule


def test_return_labeller_flips_about_its_fraction_and_answers_alike_in_any_order() -> None:
    returns = np.arange(2000, dtype=np.float32)
    label = ReturnLabeller(returns, seed=3, flip=0.1)
    episodes = np.arange(2000)
    y = label(episodes)
    assert 0.07 < np.mean(y != returns) < 0.13
    order = np.random.default_rng(0).permutation(2000)
    np.testing.assert_array_equal(label(order), y[order])
    assert np.array_equal(ReturnLabeller(returns, seed=3, flip=0.0)(episodes), returns)


def test_preference_labeller_is_bradley_terry_and_symmetric() -> None:
    rng = np.random.default_rng(1)
    returns = rng.normal(0, 1, 3000).astype(np.float32)
    returns[:10] = 0.5  # ties among the first ten
    label = PreferenceLabeller(returns, seed=0, temperature=0.1)
    a, b = rng.integers(0, 3000, 4000), rng.integers(0, 3000, 4000)
    keep = a != b
    a, b = a[keep], b[keep]
    p = label(a, b)
    # asked the other way round, the same judgement
    np.testing.assert_array_equal(label(b, a).outcome, 1.0 - p.outcome)
    tie = label(np.array([0]), np.array([1]))
    assert tie.outcome[0] == 0.5
    # the error rate of σ(gap/β): a noiseless labeller errs never, a hot one often
    assert 0.01 < label.error_rate(a, b) < 0.15
    assert PreferenceLabeller(returns, 0, temperature=1e-6).error_rate(a, b) == 0.0
    assert PreferenceLabeller(returns, 0, temperature=10.0).error_rate(a, b) > 0.4


def test_rating_labeller_uses_tertiles_with_noise() -> None:
    returns = np.linspace(0, 1, 3001).astype(np.float32)
    label = RatingLabeller(returns, seed=0, threshold_noise=0.1)
    np.testing.assert_allclose(label.thresholds, [1 / 3, 2 / 3], atol=1e-3)
    r = label(np.arange(3001))
    assert set(np.unique(r.level)) == {0, 1, 2}
    assert 0.02 < label.error_rate(np.arange(3001)) < 0.3
    assert RatingLabeller(returns, 0, threshold_noise=0.0).error_rate(np.arange(3001)) == 0.0


@pytest.fixture(scope="module")
def tiny_pool(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data = tmp_path_factory.mktemp("le-data")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "spectator.cli",
            "data",
            "generate",
            "key",
            "-n",
            "260",
            "-s",
            "5",
            "-o",
            str(data / "key.npz"),
            "-q",
        ],
        check=True,
    )
    return data


@pytest.mark.parametrize("kind", ["return", "preference", "rating"])
def test_a_queried_run_asks_new_labels_each_budget_and_resumes(
    tiny_pool: Path, tmp_path: Path, kind: str
) -> None:
    budgets = (20, 40)
    record = run(
        "key", kind, "queried", 0, budgets, tmp_path, tiny_pool, test_bags=60, max_epochs=4
    )
    assert [r["labels"] for r in record["rounds"]] == [20, 40]
    asked = np.asarray(record["asked"])
    # after the last budget, the picks for the next rung of the study's ladder (50)
    assert len(asked) == 50
    if kind == "preference":
        codes = {tuple(sorted(map(int, p))) for p in asked}
        assert len(codes) == len(asked)  # no pair asked twice
        assert all(a != b for a, b in asked)
    else:
        assert len(set(asked.tolist())) == len(asked)  # no episode asked twice
    for row in record["rounds"]:
        assert row["reward_pearson"] is not None and -1 <= row["reward_pearson"] <= 1
        assert len(row["best_epochs"]) == 3
        assert row["machine"] and row["torch"]  # where it ran: runs repeat on one CPU model
    path = result_path("key", kind, "queried", 0, tmp_path)
    before = path.read_text()
    again = run("key", kind, "queried", 0, budgets, tmp_path, tiny_pool, test_bags=60, max_epochs=4)
    assert path.read_text() == before  # every budget done: nothing retrained
    assert again["rounds"] == record["rounds"]


def test_random_and_queried_share_the_first_budget_and_the_page_reports_them(
    tiny_pool: Path, tmp_path: Path
) -> None:
    runs = tmp_path / "runs"
    q = run("key", "return", "queried", 0, (20, 40), runs, tiny_pool, test_bags=60, max_epochs=4)
    r = run("key", "return", "random", 0, (20, 40), runs, tiny_pool, test_bags=60, max_epochs=4)
    assert q["rounds"][0]["reward_mse"] == r["rounds"][0]["reward_mse"]  # the same 20 labels
    page = write_report(runs, tmp_path / "docs")
    text = page.read_text()
    assert "| key | return | queried | 40 | 1 |" in text
    assert (tmp_path / "docs" / "label-efficiency-return.png").stat().st_size > 1000
    ref, _, _ = return_target(load_runs(runs), "key", "reward_mse")
    assert ref is None  # no random run reached 2,000 labels: the target row says "not run"
    assert "| key | disagreement | reward MSE | – |" in text


def test_input_features_summarise_where_and_in_what_order_each_bag_went() -> None:
    from spectator.training.bags import Bags

    T = 6
    obs = np.zeros((3, T, 2), np.float32)
    obs[1, :, 0] = np.arange(T)  # goes right
    obs[2, :, 0] = np.arange(T)[::-1]  # the same places, the other way round
    lengths = np.array([T, T, 4])
    bags = Bags(obs, lengths, np.zeros(3, np.float32))
    f = input_features(bags)
    assert f.shape == (3, 12)
    np.testing.assert_allclose(f.mean(axis=0), 0.0, atol=1e-9)
    # bag 2's first four steps only (5, 4, 3, 2): early mean 4.5, late 2.5, bag 1's 1 and 4
    raw_early = np.array([0.0, 1.0, 4.5])
    expect = (raw_early - raw_early.mean()) / raw_early.std()
    np.testing.assert_allclose(f[:, 8], expect, atol=1e-9)  # column 8: early mean of x
    assert f[1, 10] > f[2, 10]  # late mean of x: bag 1 ended further right


@pytest.mark.parametrize("rule", ["half", "cover", "mix"])
def test_a_variant_rule_picks_new_episodes_and_the_page_lists_it(
    tiny_pool: Path, tmp_path: Path, rule: str
) -> None:
    variants = tmp_path / "label_efficiency_variants"
    record = run_rule(rule, "key", 0, (20, 40), variants, tiny_pool, test_bags=60, max_epochs=4)
    base = run_rule("base", "key", 0, (20, 40), variants, tiny_pool, test_bags=60, max_epochs=4)
    asked, served = np.asarray(record["asked"]), np.asarray(base["asked"])
    assert len(asked) == 50 and len(set(asked.tolist())) == 50
    np.testing.assert_array_equal(asked[:20], served[:20])  # the same first random labels
    assert not np.array_equal(asked, served)  # then its own picks
    runs = tmp_path / "label_efficiency"
    run("key", "return", "random", 0, (20, 40), runs, tiny_pool, test_bags=60, max_epochs=4)
    text = write_report(runs, tmp_path / "docs").read_text()
    assert "## Other rules tried for return labels" in text
    assert f"| key | {rule}: " in text and "| key | base: " in text
    # the served strategy=hedged is the rule half: its row in the target table
    assert ("| key | hedged | Pearson |" in text) == (rule == "half")


def test_the_seeds_line_gives_the_spread_of_every_cell_with_several_seeds() -> None:
    from experiments.label_efficiency.report import reading_lines

    def rows(*pearsons: float) -> list[dict[str, float]]:
        return [{"reward_pearson": p} for p in pearsons]

    data = {
        ("key", "return", "random"): {400: rows(0.8, 0.9, 0.5), 1000: rows(0.9, 0.96)},
        ("key", "rating", "random"): {400: rows(0.3)},
    }
    (line,) = [x for x in reading_lines(data) if x.startswith("- **Seeds**")]
    # spreads 0.4 (three seeds: largest minus smallest) and 0.06: median 0.23
    assert "(2 cases, 1 of them with three or more)" in line
    assert "median of 0.23 (largest 0.40)" in line
    assert "1 of the 3 cells have one seed" in line


def test_a_run_with_another_forget_bias_records_it_and_the_page_sets_it_beside(
    tiny_pool: Path, tmp_path: Path
) -> None:
    study, other = tmp_path / "label_efficiency", tmp_path / "label_efficiency_forget_bias2"
    args = ("key", "return", "random", 0, (20, 40))
    base = run(*args, study, tiny_pool, test_bags=60, max_epochs=4)
    record = run(*args, other, tiny_pool, test_bags=60, max_epochs=4, forget_bias=2.0)
    assert "forget_bias" not in base and record["forget_bias"] == 2.0
    # the same labels, other members: another fit
    assert record["rounds"][0]["reward_mse"] != base["rounds"][0]["reward_mse"]
    with pytest.raises(SystemExit, match=r"forget bias 2\.0, not None"):
        run(*args, other, tiny_pool, test_bags=60, max_epochs=4)
    text = write_report(study, tmp_path / "docs").read_text()
    assert "## Forget-gate bias 2" in text
    (row,) = [x for x in text.splitlines() if x.startswith("| key | return | random | 0.")]
    cells = row.split(" | ")
    assert cells[5] == "40" and cells[6] == "1, 1"
    assert cells[7] == f"{base['rounds'][1]['reward_pearson']:.3g}"
    assert cells[8].startswith(f"{record['rounds'][1]['reward_pearson']:.3g} (")


def test_the_readme_line_of_the_forget_bias_runs_gives_their_target_cells(tmp_path: Path) -> None:
    import json

    from experiments.label_efficiency.report import forget_bias_summary, load_runs

    def record(kind: str, strategy: str, seed: int, rounds: dict[int, float]) -> None:
        path = tmp_path / "charger" / f"{kind}-{strategy}-s{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = [{"labels": n, "reward_pearson": r} for n, r in rounds.items()]
        path.write_text(json.dumps({"task": "charger", "kind": kind, "strategy": strategy,
                                    "seed": seed, "rounds": rows}))  # fmt: skip

    assert forget_bias_summary(load_runs(tmp_path)) == []
    for seed, r in enumerate((0.94, 0.96, 0.93)):
        record("preference", "queried", seed, {1000: 0.5, 2000: r})
    record("return", "random", 0, {2000: 0.958})
    record("return", "queried", 0, {400: 0.9})
    (_, line) = forget_bias_summary(load_runs(tmp_path))
    assert "charger queried pairs at 2,000 0.94 (n 3)" in line
    assert (
        "charger return labels, queried at 400 0.9 against random at 2,000 0.958 (n 1, 1)" in line
    )


def test_spare_members_train_and_the_most_agreeing_are_kept_and_recorded(
    tiny_pool: Path, tmp_path: Path
) -> None:
    from spectator.training.ensembles import most_agreeing

    args = ("key", "preference", "queried", 0, (20, 40))
    record = run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=4, spare=2)
    assert record["spare"] == 2 and record["members"] == 3
    for row in record["rounds"]:
        assert len(row["best_epochs"]) == 5  # five trained ...
        agreement = np.asarray(row["agreement"])
        assert agreement.shape == (5, 5)
        assert row["kept"] == most_agreeing(agreement, 3)  # ... the three that agree kept
        assert len(row["member_pearson"]) == 5  # each member's own fit, scored after the pick
    with pytest.raises(SystemExit, match="2 spare members, not 0"):
        run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=4)
    plain = run(*args, tmp_path / "plain", tiny_pool, test_bags=60, max_epochs=4)
    assert "spare" not in plain
    assert all("kept" not in row for row in plain["rounds"])


def test_a_batch_cap_caps_the_rules_batch_size_and_a_resume_must_match(
    tiny_pool: Path, tmp_path: Path
) -> None:
    args = ("key", "preference", "random", 0, (20, 40))
    record = run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=1, max_batch=4)
    assert [r["batch_size"] for r in record["rounds"]] == [4, 4] and record["max_batch"] == 4
    with pytest.raises(SystemExit, match="capped at 4, not None"):
        run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=1)
    with pytest.raises(SystemExit, match="at least 1"):
        run(*args, tmp_path / "zero", tiny_pool, test_bags=60, max_epochs=1, max_batch=0)
    plain = run(*args, tmp_path / "plain", tiny_pool, test_bags=60, max_epochs=1)
    assert [r["batch_size"] for r in plain["rounds"]] == [8, 8]  # the rule's smallest
    assert "max_batch" not in plain


def test_another_ensemble_size_trains_that_many_members_and_a_resume_must_match(
    tiny_pool: Path, tmp_path: Path
) -> None:
    args = ("key", "return", "queried", 0, (20, 40))
    record = run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=1, members=2)
    assert record["members"] == 2
    assert [len(r["best_epochs"]) for r in record["rounds"]] == [2, 2]
    with pytest.raises(SystemExit, match="2 members, not 3"):
        run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=1)
    with pytest.raises(SystemExit, match="at least 1"):
        run(*args, tmp_path / "none", tiny_pool, test_bags=60, max_epochs=1, members=0)


def test_the_agreement_section_and_readme_line_read_the_spare_member_runs(tmp_path: Path) -> None:
    import json

    from experiments.label_efficiency.report import agreement_lines, agreement_summary, load_runs

    def record(root: Path, seed: int, rounds: dict[int, float], kept: list[int] | None) -> None:
        path = root / "charger" / f"preference-queried-s{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        extra = {} if kept is None else {"kept": kept}
        rows = [
            {"labels": n, "reward_pearson": r, "seconds": 10.0 * n / 1000, **extra}
            for n, r in rounds.items()
        ]
        head = {"task": "charger", "kind": "preference", "strategy": "queried", "seed": seed}
        path.write_text(json.dumps({**head, "rounds": rows}))

    spare, bias2 = tmp_path / "agreement", tmp_path / "bias2"
    assert agreement_lines({}, {}) == [] and agreement_summary({}) == []
    for seed, (r, kept) in enumerate(((0.951, [0, 1, 4]), (0.96, [0, 1, 2]), (0.948, [1, 3, 5]))):
        record(spare, seed, {1000: 0.9, 2000: r}, kept)
        record(bias2, seed, {1000: 0.89, 2000: r - 0.01}, None)
    lines = "\n".join(agreement_lines(load_runs(spare), load_runs(bias2)))
    assert "| charger | preference | 0.89 → 0.94 | 0.9 → 0.95 |" in lines
    assert "| 2,000 | 3, 3 | 0.941 (0.941, 0.950, 0.938) | 0.951 (0.951, 0.960, 0.948) |" in lines
    assert "other than the first 3 trained in 4 of the 6" in lines  # seeds 0 and 2, twice each
    assert "| charger | queried | 0.951 | 2,000 | 3 | met |" in lines  # the target, read off them
    assert "Return labels" not in lines  # none of those ran here
    (_, line) = agreement_summary(load_runs(spare))
    assert "charger 0.951 (n 3; 0.951, 0.960, 0.948): met" in line


def test_the_agreement_section_reads_the_return_target_off_its_runs_and_the_bias2_bar(
    tmp_path: Path,
) -> None:
    import json

    from experiments.label_efficiency.report import agreement_lines, load_runs

    def record(root: Path, kind: str, strategy: str, rows: list[dict[str, float]]) -> None:
        path = root / "key" / f"{kind}-{strategy}-s0.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        head = {"task": "key", "kind": kind, "strategy": strategy, "seed": 0}
        path.write_text(json.dumps({**head, "rounds": rows}))

    spare, bias2 = tmp_path / "agreement", tmp_path / "bias2"
    record(
        bias2, "return", "random", [{"labels": 2000, "reward_pearson": 0.93, "reward_mse": 0.004}]
    )
    record(
        bias2, "return", "queried", [{"labels": 400, "reward_pearson": 0.88, "reward_mse": 0.01}]
    )
    row = {"labels": 400, "reward_pearson": 0.94, "reward_mse": 0.003, "kept": [0, 2, 5],
           "member_pearson": [0.9, 0.1, 0.8, 0.2, 0.3, 0.7]}  # fmt: skip
    record(spare, "return", "queried", [row])
    lines = "\n".join(agreement_lines(load_runs(spare), load_runs(bias2)))
    assert "| key | return | 0.88 | 0.94 | 400 | 1, 1 | 0.88 (0.880) | 0.94 (0.940) |" in lines
    assert "| key | disagreement | Pearson | 0.93 | 0.94 | 400 | 1, 1 | met |" in lines
    assert "on both figures on 1 of 1 tasks (key)" in lines
    assert "(1 ensembles, runs started after it was added), the kept 3 were the best 3" in lines
    assert "by per-step Pearson in 1; the kept members' mean Pearson 0.8, the others' 0.2." in lines


def test_the_batch_section_sets_capped_runs_beside_their_control_and_reads_the_target(
    tmp_path: Path,
) -> None:
    import json

    from experiments.label_efficiency.report import batch_lines, batch_summary, load_runs

    def record(root: Path, task: str, seed: int, rounds: dict[int, tuple[float, int]]) -> None:
        path = root / task / f"preference-queried-s{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            {"labels": n, "reward_pearson": r, "reward_mse": 0.01, "batch_size": b}
            for n, (r, b) in rounds.items()
        ]
        head = {"task": task, "kind": "preference", "strategy": "queried", "seed": seed}
        path.write_text(json.dumps({**head, "rounds": rows}))

    capped, control, bias2 = tmp_path / "c16", tmp_path / "c32", tmp_path / "b2"
    assert batch_lines({}, {}, {}) == [] and batch_summary({}, {}) == []
    for seed, (r16, r32, old) in enumerate(((0.96, 0.94, 0.944), (0.95, 0.96, 0.962),
                                            (0.97, 0.93, 0.929))):  # fmt: skip
        record(capped, "charger", seed, {1000: (0.9 + seed / 100, 16), 2000: (r16, 16)})
        # the control repeats the capped runs below 2,000, except seed 2's
        record(control, "charger", seed, {1000: (0.9 + seed / 100 + (seed == 2), 16),
                                          2000: (r32, 32)})  # fmt: skip
        record(bias2, "charger", seed, {1000: (0.89, 16), 2000: (old, 32)})
    record(capped, "key", 0, {2000: (0.99, 16)})
    record(bias2, "key", 0, {2000: (0.98, 32)})
    lines = "\n".join(batch_lines(load_runs(capped), load_runs(control), load_runs(bias2)))
    assert (
        "| charger | queried | 2,000 | 32 | 16 | 0.944 (0.944, 0.962, 0.929) | "
        "0.94 (0.940, 0.960, 0.930) | 0.96 (0.960, 0.950, 0.970) |" in lines
    )
    assert "| key | queried | 2,000 | 32 | 16 | 0.98 (0.980) | – (–) | 0.99 (0.990) |" in lines
    assert "charger queried: 2 of 3 (the bias-2 runs: 0 of 3)" in lines
    assert "| charger | queried | 0.960 | 2,000 | 3 | met |" in lines
    assert "Return labels" not in lines
    assert "| not run |" not in lines  # no random pairs ran here or in the bias-2 runs
    (_, line) = batch_summary(load_runs(capped), load_runs(control))
    assert (
        "key 0.99 (n 1; 0.990): met; charger 0.96 (n 3; 0.960, 0.950, 0.970; the rule's "
        "batch on the same machine 0.94 (0.940, 0.960, 0.930)): met." in line
    )


def test_the_members_section_sets_larger_ensembles_beside_three_and_reads_the_target(
    tmp_path: Path,
) -> None:
    import json

    from experiments.label_efficiency.report import load_runs, members_lines, members_summary

    def record(
        root: Path, seed: int, rounds: dict[int, float], members: int, task: str = "charger"
    ) -> None:
        path = root / task / f"preference-queried-s{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            {"labels": n, "reward_pearson": r, "seconds": 100.0, "best_epochs": [9] * members}
            for n, r in rounds.items()
        ]
        head = {"task": task, "kind": "preference", "strategy": "queried", "seed": seed}
        path.write_text(json.dumps({**head, "rounds": rows}))

    five, control, bias2 = tmp_path / "m5", tmp_path / "c32", tmp_path / "b2"
    record(five, 0, {2000: 0.99}, 5, "key")
    record(bias2, 0, {2000: 0.98}, 3, "key")  # no control for Key
    assert members_lines({}, {}, {}) == [] and members_summary({}) == []
    for seed, r in enumerate((0.955, 0.948, 0.962)):
        record(five, seed, {1000: 0.91, 2000: r}, 5)
        record(control, seed, {1000: 0.9, 2000: r - 0.01}, 3)
        record(bias2, seed, {2000: 0.94}, 3)
    lines = "\n".join(members_lines(load_runs(five), load_runs(control), load_runs(bias2)))
    assert "## Ensembles of 5 members" in lines
    assert (
        "| charger | preference | queried | control | 0.9 → 0.94 | 0.91 → 0.95 | 2,000 | "
        "0.945 (0.945, 0.938, 0.952) | 0.955 (0.955, 0.948, 0.962) |" in lines
    )
    assert "| queried | bias 2 | 0.94 | 0.91 → 0.95 | 2,000 | 0.94 (0.940, 0.940, 0.940) |" in lines
    assert "| charger | queried | 0.955 | 2,000 | 3 | met |" in lines
    assert "| not run |" not in lines
    assert "The queried preference runs of Key and Charger again" in lines
    assert "| key | preference | queried | bias 2 | 0.98 | 0.99 | 2,000 |" in lines
    assert "| key | preference | queried | control |" not in lines
    assert (
        "(more members: 5): key: bias 2 1 of 1, more members 1 of 1; charger: bias 2 0 of 3, "
        "control 1 of 3, more members 2 of 3." in lines
    )
    (_, line) = members_summary(load_runs(five))
    assert "5 members a budget instead of 3" in line
    assert "key 0.99 (n 1; 0.990): met; charger 0.955 (n 3; 0.955, 0.948, 0.962): met." in line


def test_a_huber_return_loss_is_recorded_changes_the_fit_and_a_resume_must_match(
    tiny_pool: Path, tmp_path: Path
) -> None:
    args = ("key", "return", "random", 0, (20, 40))
    record = run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=2, huber=0.5)
    assert record["huber"] == 0.5
    with pytest.raises(SystemExit, match=r"a Huber return loss at 0\.5, not None"):
        run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=2)
    with pytest.raises(SystemExit, match="must be positive"):
        run(*args, tmp_path / "zero", tiny_pool, test_bags=60, max_epochs=2, huber=0.0)
    plain = run(*args, tmp_path / "plain", tiny_pool, test_bags=60, max_epochs=2)
    assert "huber" not in plain and plain["max_epochs"] == 2
    with pytest.raises(SystemExit, match="at most 2 epochs, not 3"):
        run(*args, tmp_path / "plain", tiny_pool, test_bags=60, max_epochs=3)
    with pytest.raises(SystemExit, match="at least 1"):
        run(*args, tmp_path / "none", tiny_pool, test_bags=60, max_epochs=0)
    # the same labels and starts, another loss: another fit
    assert [r["reward_mse"] for r in record["rounds"]] != [r["reward_mse"] for r in plain["rounds"]]


def write_record(
    root: Path, task: str, strategy: str, seed: int, rounds: dict[int, float], **row: Any
) -> None:
    """A made-up return-label record: each budget's per-step Pearson, its MSE 1 − Pearson,
    and ``row``'s fields in every round."""
    import json

    path = root / task / f"return-{strategy}-s{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [
        {"labels": n, "reward_pearson": r, "reward_mse": round(1 - r, 4), **row}
        for n, r in rounds.items()
    ]
    head = {"task": task, "kind": "return", "strategy": strategy, "seed": seed}
    path.write_text(json.dumps({**head, "rounds": rows}))


def test_the_huber_section_sets_each_arm_beside_the_control_and_reads_the_target(
    tmp_path: Path,
) -> None:
    from experiments.label_efficiency.report import load_runs, loss_lines, loss_summary

    record = write_record
    squared, huber, longer = tmp_path / "sq", tmp_path / "hu", tmp_path / "ep"
    for seed in range(3):
        record(squared, "key", "queried", seed, {200: 0.5, 400: 0.80 + seed / 100})
        record(squared, "key", "random", seed, {400: 0.7, 2000: 0.93})
        record(huber, "key", "queried", seed, {200: 0.6, 400: 0.85 + seed / 100})
        record(huber, "key", "random", seed, {400: 0.8, 2000: 0.95 - seed / 100})
        record(longer, "key", "queried", seed, {200: 0.95, 400: 0.96})
        record(squared, "charger", "queried", seed, {400: 0.9})
        record(squared, "charger", "random", seed, {2000: 0.88})
    arms = [
        ("sq", "squared error", load_runs(squared)),
        ("hu", "Huber 0.5", load_runs(huber)),
        ("ep", "Huber, 300 epochs", load_runs(longer)),
    ]
    assert loss_lines([]) == [] and loss_summary([]) == []
    lines = "\n".join(loss_lines(arms))
    assert "## Return labels with a Huber loss" in lines
    assert "| squared error | Huber 0.5 | Huber, 300 epochs |" in lines
    assert (
        "| key | queried | 400 | 0.81 (0.800, 0.810, 0.820); MSE 0.19 | "
        "0.86 (0.850, 0.860, 0.870); MSE 0.14 | 0.96 (0.960, 0.960, 0.960); MSE 0.04 |" in lines
    )
    assert "| key | random | 2,000 | 0.93 (0.930, 0.930, 0.930); MSE 0.07 | 0.94 (" in lines
    # the levers are compared with the Huber arm they add to, the Huber arm with the control
    assert (
        "Huber 0.5 above squared error: queried at 400 in 3 of 3, random at 400 in 3 of 3, "
        "random at 2,000 in 2 of 3; Huber, 300 epochs above Huber 0.5: queried at 400 in 3 of 3."
        in lines
    )
    assert (
        "| Huber 0.5 | key | its own | 0.94 / 0.06 | 0.86 / 0.14 | not reached | missed |" in lines
    )
    # the 300-epoch arm has no random runs: the Huber arm's are its bar, reached at 200
    assert (
        "| Huber, 300 epochs | key | Huber 0.5's | 0.94 / 0.06 | 0.96 / 0.04 | 200 | met |" in lines
    )
    assert "| squared error | charger | its own | 0.88 / 0.12 | 0.9 / 0.1 | 400 | met |" in lines
    assert (
        "squared error: 1 of 2 (charger); Huber 0.5: 0 of 1; Huber, 300 epochs: 1 of 1 (key)."
        in lines
    )
    assert "Reached below 400 but not at 400 itself" not in lines
    (_, line) = loss_summary(arms)
    assert "Pearson, key 0.93 → 0.94)" in line
    assert (
        "squared error 1 of 2 (charger); Huber 0.5 0 of 1; Huber, 300 epochs 1 of 1 (key)." in line
    )
    assert (
        "Queried labels at 400 above random ones at 400, seed by seed: squared error 3 of 3; "
        in (lines)
    )
    # a bar reached at 200 that the medians at 400 fall short of again is said so
    for seed in range(3):
        record(longer, "key", "queried", seed, {200: 0.95, 400: 0.90})
    arms[2] = ("ep", "Huber, 300 epochs", load_runs(longer))
    lines = "\n".join(loss_lines(arms))
    assert (
        "Reached below 400 but not at 400 itself (the rule counts the fewest labels as good; "
        "a run that fitted at one budget can stall at the next, as Timer's do): Huber, 300 "
        "epochs on key (at 200; at 400 0.9 / 0.1 against 0.94 / 0.06)." in lines
    )
    assert "Huber, 300 epochs on key (at 200;" in loss_summary(arms)[1]


def test_unsuspected_keeps_labels_near_the_fit_and_leaves_out_the_far_ones() -> None:
    from experiments.label_efficiency.study import unsuspected

    rng = np.random.default_rng(0)
    truth = rng.normal(0, 3, 400).astype(np.float32)
    predicted = truth + rng.normal(0, 0.3, 400).astype(np.float32)
    labels = truth.copy()
    wrong = rng.choice(400, 40, replace=False)
    labels[wrong] = truth[wrong] + rng.choice([-1, 1], 40) * rng.uniform(4, 8, 40)
    keep = unsuspected(labels, predicted, 3.0)
    assert not keep[wrong].any()  # every wrong label far from the fit is left out
    assert keep.sum() >= 360 - 4  # and almost no right one
    # a fit that matches its labels exactly leaves out nothing: the scale has a floor
    assert unsuspected(truth, truth, 3.0).all()
    assert unsuspected(truth, truth + 0.01, 3.0).all()


def test_noiseless_labels_and_left_out_suspects_are_recorded_and_a_resume_must_match(
    tiny_pool: Path, tmp_path: Path
) -> None:
    from experiments.label_efficiency.study import _labeller, _random_order, load_pool

    args = ("key", "return", "random", 0, (20, 40))
    clean = run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=2, flip=0.0)
    assert clean["flip"] == 0.0 and clean["labeller"] == {"flip": 0.0}
    with pytest.raises(SystemExit, match=r"return-label noise 0\.0, not 0\.1"):
        run(*args, tmp_path, tiny_pool, test_bags=60, max_epochs=2)
    with pytest.raises(SystemExit, match="needs --kind return"):
        run("key", "rating", "random", 0, (20,), tmp_path / "r", tiny_pool, flip=0.0)
    with pytest.raises(SystemExit, match="needs --kind return"):
        run("key", "preference", "random", 0, (20,), tmp_path / "p", tiny_pool, clean=3.0)
    with pytest.raises(SystemExit, match="must be positive"):
        run(*args, tmp_path / "z", tiny_pool, test_bags=60, max_epochs=2, clean=0.0)
    # the noisy labeller, twice trained with suspects left out: each budget records what it left
    # out, counted against the true returns
    budgets = (40, 120)
    cleaned = run(
        *args[:4], budgets, tmp_path / "c", tiny_pool, test_bags=60, max_epochs=2, clean=1.0
    )
    assert cleaned["clean"] == 1.0 and "flip" not in cleaned
    pool = load_pool("key", tiny_pool, 60)
    labeller = _labeller("return", pool.pool, 0)
    for row in cleaned["rounds"]:
        n = row["labels"]
        info = row["cleaned"]
        asked = _random_order("return", pool.pool, 0, n)
        wrong = int(np.sum(~np.isclose(labeller(asked), pool.pool.returns[asked], atol=1e-5)))
        assert wrong > 0 or n < max(budgets)
        assert info["left_out_wrong"] + info["kept_wrong"] == wrong
        assert 0 < info["left_out"] < n  # a cut of one scale leaves some out, not all
    with pytest.raises(SystemExit, match=r"suspect labels left out at 1\.0, not None"):
        run(*args[:4], budgets, tmp_path / "c", tiny_pool, test_bags=60, max_epochs=2)


def test_the_noise_section_gives_the_noises_share_what_was_left_out_and_the_target(
    tmp_path: Path,
) -> None:
    from experiments.label_efficiency.report import load_runs, noise_lines, noise_summary

    def record(root: Path, strategy: str, seed: int, rounds: dict[int, float], **row: Any) -> None:
        write_record(root, "key", strategy, seed, rounds, **row)

    control, clean, left = tmp_path / "c", tmp_path / "n", tmp_path / "l"
    cleaned = {"cut": 3.0, "left_out": 30, "left_out_wrong": 24, "kept_wrong": 6}
    for seed in range(3):
        record(control, "queried", seed, {400: 0.85})
        record(control, "random", seed, {400: 0.80, 2000: 0.95})
        record(clean, "queried", seed, {400: 0.96})
        record(clean, "random", seed, {400: 0.89 + seed / 100, 2000: 0.97})
        record(left, "queried", seed, {400: 0.87 - seed / 100}, cleaned=cleaned)
        record(left, "random", seed, {400: 0.82, 2000: 0.95}, cleaned=cleaned)
    arms = [
        ("c", "Huber 0.5 (control)", load_runs(control)),
        ("n", "noiseless labels", load_runs(clean)),
        ("l", "suspects left out", load_runs(left)),
    ]
    assert noise_lines([]) == [] and noise_summary([]) == []
    lines = "\n".join(noise_lines(arms))
    assert "## Noise or number: noiseless labels, and suspect labels left out" in lines
    assert "| Huber 0.5 (control) | noiseless labels | suspects left out |" in lines
    # the noise's share of the gap from 400 to 2,000 random labels: (0.9 - 0.8) / (0.95 - 0.8)
    assert (
        "key: 0.8 noisy, 0.9 noiseless at 400, 0.95 noisy at 2,000 (67% of the gap); noiseless "
        "queried labels at 400 0.96. Without noise, 400 random labels fitted as well as the "
        "noisy labeller's 2,000 on 0 of 1 tasks." in lines
    )
    assert (
        "noiseless labels above the control: queried at 400 in 3 of 3, random at 400 in 3 of 3, "
        "random at 2,000 in 3 of 3; suspects left out above the control: queried at 400 in 2 "
        "of 3" in lines
    )
    # summed over the 3 seeds: 90 left out, 72 of them wrong, 18 wrong kept
    assert "| key | queried | 3 | 90 | 72 | 18 | 80% | 80% |" in lines
    assert "| noiseless labels | key | its own | 0.97 / 0.03 | 0.96 / 0.04 | not reached |" in (
        lines
    )
    assert "| suspects left out | key | its own | 0.95 / 0.05 | 0.86 / 0.14 | not reached |" in (
        lines
    )
    (_, line) = noise_summary(arms)
    assert "67% of the gap" in line and "0 of 1 tasks." in line
    assert "Huber 0.5 (control) 0 of 1; noiseless labels 0 of 1; suspects left out 0 of 1." in line
    # noiseless runs that fitted worse than the noisy ones (a training failure) get no share
    for seed in range(3):
        record(clean, "random", seed, {400: 0.7, 2000: 0.97})
    arms[1] = ("n", "noiseless labels", load_runs(clean))
    assert "0.7 noiseless at 400, 0.95 noisy at 2,000 (the noiseless runs below the noisy" in (
        "\n".join(noise_lines(arms))
    )


def test_where_splits_the_test_steps_by_what_is_paid_and_the_page_tabulates_it(
    tiny_pool: Path, tmp_path: Path
) -> None:
    from experiments.label_efficiency.report import load_where, where_lines
    from experiments.label_efficiency.study import load_pool
    from experiments.label_efficiency.where import KINDS_OF_STEP, step_kinds, where_run

    test = load_pool("key", tiny_pool, 60).test
    kinds = step_kinds(test)
    assert test.rewards is not None
    valid = np.arange(test.observations.shape[1])[None, :] < test.lengths[:, None]
    # the kinds partition the valid steps; Key pays only in the box, never negatively
    assert sum(int(m.sum()) for m in kinds.values()) == int(valid.sum())
    assert not np.logical_and(kinds["box, paid"], kinds["elsewhere"]).any()
    assert kinds["box, paid"].any() and kinds["box, unpaid"].any()
    assert not kinds["box, penalised"].any()
    assert (test.rewards[kinds["elsewhere"]] == 0).all()
    record = where_run("key", 0, (20, 40), tmp_path, tiny_pool, test_bags=60, max_epochs=2)
    assert [r["labels"] for r in record["rounds"]] == [20, 40]
    for row in record["rounds"]:
        shares = [row[k]["error_share"] for k in KINDS_OF_STEP if row[k]["steps"]]
        assert abs(sum(shares) - 1) < 1e-6
        assert row["box, paid"]["mean_true"] > 0 and row["box, unpaid"]["mean_true"] == 0
        assert row["box, penalised"] == {"steps": 0}
    path = tmp_path / "key-s0.json"
    before = path.read_text()
    where_run("key", 0, (20, 40), tmp_path, tiny_pool, test_bags=60, max_epochs=2)
    assert path.read_text() == before  # done: nothing retrained
    with pytest.raises(SystemExit, match=r"flip 0\.0 and Huber 0\.5, not 0\.1 and 0\.5"):
        where_run("key", 0, (20,), tmp_path, tiny_pool, flip=0.1, test_bags=60)
    assert where_lines({}) == []
    lines = "\n".join(where_lines(load_where(tmp_path)))
    assert "| task | labels | seeds | per-step Pearson | box, paid | box, unpaid | elsewhere |" in (
        lines
    )
    assert "| key | 20 | 1 | " in lines and "| key | 40 | 1 | " in lines


def test_recheck_counts_the_wrong_labels_a_ranking_puts_first_and_the_page_sums_them(
    tiny_pool: Path, tmp_path: Path
) -> None:
    from experiments.label_efficiency.recheck import RANKINGS, recheck_run, wrong_at
    from experiments.label_efficiency.report import load_recheck, recheck_lines, recheck_summary

    score = np.array([0.1, 5.0, 0.2, 3.0, 0.3])
    wrong = np.array([False, True, False, False, True])
    assert [wrong_at(score, wrong, k) for k in (1, 2, 5)] == [1, 1, 2]
    record = recheck_run("key", 0, 120, tmp_path, tiny_pool, test_bags=60, max_epochs=2)
    assert record["labels"] == 120 and 0 <= record["far_wrong"] <= record["wrong"] <= 120
    for ranking in RANKINGS:
        counts = record["top"][ranking]
        assert list(counts) == ["6", "12", "24"]
        found = [counts[k]["wrong"] for k in counts]
        assert found == sorted(found) and found[-1] <= record["wrong"]  # more checked, more found
        assert all(counts[k]["far_wrong"] <= counts[k]["wrong"] for k in counts)
    assert recheck_run("key", 0, 120, tmp_path, tiny_pool) == record  # done: read back
    with pytest.raises(SystemExit, match="ranked 120 labels, not 80"):
        recheck_run("key", 0, 80, tmp_path, tiny_pool)
    assert recheck_lines({}) == []
    lines = "\n".join(recheck_lines(load_recheck(tmp_path)))
    assert "### Labels to re-check" in lines
    assert "| task | seeds | wrong labels | ranked by | first 6 a seed | first 12 a seed |" in lines
    wrong_now = record["wrong"]
    assert f"| key | 1 | {wrong_now} of 120 ({record['far_wrong']} far) | residual |" in lines
    found = record["top"]["residual"]["12"]["far_wrong"]
    (_, line) = recheck_summary(load_recheck(tmp_path))
    assert line.startswith("Re-checking the first 10% of 120 noisy return labels")
    assert f"key {found} of {record['far_wrong']} (" in line and ", 1 seeds)." in line
    assert recheck_summary({}) == []
