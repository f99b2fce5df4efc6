"""A CSC model trained on pairwise preferences alone: its per-step fit to the true reward.

Run: ``python -m benchmarks.preference_only [--task key] [--pairs 2000] [--seeds 0 1 2]
[--no-write]``. Needs ``data/<task>.npz`` (``spectator data generate <task>``). Writes the
``preference_only_<task>`` section of docs/benchmarks.md.

The task's 5,000 random-policy bags, split 80/10/10 (split seed 0). The training bags lose
their return labels; instead ``--pairs`` pairs of distinct training bags, drawn uniformly,
are labelled by a noiseless labeller from the bags' true returns (``noiseless_preferences``:
a ≻ b when a's return is higher, a tie when they are equal; pairs of a bag with itself
dropped), and an eighth as many validation pairs. The model (the task's CSC preset and
recipe, ``training/label_forms.py``'s Bradley–Terry loss with τ = 1) is trained and scored
on the test bags by ``evaluate_fit`` once per seed of ``--seeds`` (default 0 1 2):
per-step Spearman and Pearson correlation of its rewards with the oracle's, and the
per-step MSE after the best affine map. Issue 21's target: a per-step correlation of at
least 0.95 on Key and Charger within 2,000 pairs.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from benchmarks.report import machine_line, markdown_table, write_section
from spectator.models import build_model
from spectator.tasks.registry import get_task
from spectator.training.bags import Bags
from spectator.training.datasets import split_indices
from spectator.training.label_forms import FormLabels, LabelForms, noiseless_preferences
from spectator.training.metrics import evaluate_fit
from spectator.training.mil_training import train_model
from spectator.training.recipes import recipe_for
from spectator.training.runs import _model_config, dataset_bags

TARGET = 0.95


def _unlabelled(bags: Bags) -> Bags:
    n = len(bags)
    return replace(bags, returns=np.full(n, np.nan, np.float32), has_return=np.zeros(n, bool))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="key")
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()
    bags, _ = dataset_bags(Path(f"data/{args.task}.npz"))
    train_idx, val_idx, test_idx = split_indices(len(bags), seed=0)
    train, val, test = bags.subset(train_idx), bags.subset(val_idx), bags.subset(test_idx)
    config = _model_config("csc", get_task(args.task), train)
    rows, pearsons = [], []
    for seed in args.seeds:
        rng = np.random.default_rng(seed)
        val_pairs = noiseless_preferences(val.returns, max(args.pairs // 8, 1), rng)
        forms = LabelForms(
            train=FormLabels(preferences=noiseless_preferences(train.returns, args.pairs, rng)),
            val=FormLabels(preferences=val_pairs),
        )
        torch.manual_seed(seed)
        model = build_model(config)
        recipe = replace(recipe_for(args.task, "csc"), seed=seed)
        start = time.perf_counter()
        result = train_model(model, _unlabelled(train), _unlabelled(val), recipe, forms=forms)
        seconds = time.perf_counter() - start
        fit = evaluate_fit(model, test)
        ties = float(np.mean(forms.train.preferences.outcome == 0.5))
        figures = (fit.reward_spearman, fit.reward_pearson, fit.reward_affine_mse,
                   fit.return_spearman)  # fmt: skip
        row = [args.task, str(seed), f"{args.pairs:,}", f"{ties:.0%}",
               f"{result.best_epoch}/{result.epochs_run}"]  # fmt: skip
        row += ["–" if v is None else f"{v:.3g}" for v in figures] + [f"{seconds:.0f}"]
        rows.append(row)
        pearsons.append(fit.reward_pearson or 0.0)
        print(" | ".join(row), flush=True)
    median = float(np.median(pearsons))
    met = sum(p >= TARGET for p in pearsons)
    body = (
        f"## Preferences alone (`python -m benchmarks.preference_only --task {args.task}`)\n\n"
        f"{machine_line(load)}\n\n"
        f"CSC at the {args.task} recipe, trained on {args.pairs:,} noiseless pairwise "
        "preferences between training bags (no return labels), one run per seed (the pairs' "
        "draw and the model's); scored on the 500 test bags against the oracle's per-step "
        "rewards.\n\n"
        + markdown_table(
            [
                "task",
                "seed",
                "pairs",
                "ties",
                "best / epochs",
                "per-step Spearman",
                "per-step Pearson",
                "per-step MSE after the best affine map",
                "return Spearman",
                "s",
            ],
            rows,
        )
        + f"\nPer-step linear (Pearson) correlation: median {median:.3f} over "
        f"{len(pearsons)} seeds, {met} of them at or above {TARGET} (target ≥ {TARGET} "
        f"within 2,000 pairs: {'met' if median >= TARGET else 'missed'} by the median). The "
        "rank (Spearman) figure is the stricter one where most true per-step rewards are tied "
        "(zero): it also asks the model to order the steps the oracle does not tell apart.\n"
    )
    print(body)
    if not args.no_write:
        write_section(f"preference_only_{args.task}", body)


if __name__ == "__main__":
    main()
