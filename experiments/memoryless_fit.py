"""How well can a model without memory predict the toy bags' returns? A least-squares answer.

The Instance Space NN sums a function of each instance alone, so no training can take its
return MSE below the best *additive* predictor ``R ≈ Σ_t f(s_t)``. This module fits such a
predictor by least squares, with ``f`` a polynomial of degree ``--degree`` in the
instance's two values, on each repeat's training split (split seed = repeat, as
``spectator train``), and scores it on that repeat's test split, beside the Instance Space NN
runs of the same repeats and the paper's figure. A polynomial is a subset of all functions,
so the fit is an upper bound on the floor of a memoryless model on this data, but on Push
and Dial, whose rewards are linear in the instance's value, degree 3 scores within 0.01 of
degree 1.

Run as ``python -m experiments.memoryless_fit [--runs runs] [--doc docs/paper/memoryless_fit.md]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
from itertools import combinations_with_replacement
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from experiments.doc_sections import write_section
from experiments.paper_figures import PAPER_MSE
from spectator.training.datasets import load_dataset, split_indices

__all__ = ["additive_fit_mse", "memoryless_table"]

TOY_TASKS = ("toggle_switch", "push_switch", "dial")


def _bag_features(
    observations: NDArray[np.floating], lengths: NDArray[np.integer], degree: int
) -> NDArray[np.float64]:
    """Each bag's sum over its real steps of every monomial of degree ≤ ``degree``."""
    obs = observations.astype(np.float64)
    _, steps, dims = obs.shape
    mask = (np.arange(steps)[None, :] < lengths[:, None]).astype(np.float64)
    columns = [mask]
    for d in range(1, degree + 1):
        for combo in combinations_with_replacement(range(dims), d):
            columns.append(np.prod(obs[:, :, list(combo)], axis=2) * mask)
    return np.stack([c.sum(axis=1) for c in columns], axis=1)


def _fit_mse(x: NDArray[np.float64], y: NDArray[np.float64], repeat: int) -> float:
    train, _, test = split_indices(len(y), seed=repeat)
    weights, *_ = np.linalg.lstsq(x[train], y[train], rcond=None)
    return float(np.mean((x[test] @ weights - y[test]) ** 2))


def _features_and_returns(
    dataset_path: Path, degree: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    data = load_dataset(dataset_path)
    return _bag_features(data.observations, data.lengths, degree), data.returns.astype(np.float64)


def additive_fit_mse(dataset_path: Path, repeat: int, degree: int = 3) -> float:
    """Test return MSE of the least-squares additive predictor fitted on ``repeat``'s
    training split."""
    return _fit_mse(*_features_and_returns(dataset_path, degree), repeat)


def _mean_sem(values: list[float]) -> str:
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.3f} ± {sem:.3f}"


def memoryless_table(runs: Path, data: Path, degree: int = 3) -> str:
    """Markdown: per toy task, the additive fit and the Instance Space NN runs, per repeat."""
    lines = [
        f"| task | additive fit, degree {degree} (per repeat) | mean ± SEM "
        "| Instance Space NN (per repeat) | mean ± SEM | paper's ISNN |",
        "|---|---|---|---|---|---|",
    ]
    for task in TOY_TASKS:
        dataset = data / f"{task}.npz"
        if not dataset.exists():
            continue
        metrics = [
            json.loads(p.read_text())
            for p in sorted((runs / task / "isnn").glob("r*/metrics.json"))
        ]
        repeats = [m["split_seed"] for m in metrics] or [0, 1, 2, 3, 4]
        isnn = [m["test_return_mse"] for m in metrics]
        x, y = _features_and_returns(dataset, degree)  # once per task, not per repeat
        fits = [_fit_mse(x, y, r) for r in repeats]
        paper_mean, paper_sem = PAPER_MSE[task]["isnn"]["return"]
        lines.append(
            f"| {task} | {', '.join(f'{v:.3f}' for v in fits)} | {_mean_sem(fits)} | "
            f"{', '.join(f'{v:.3f}' for v in isnn) or '–'} | "
            f"{_mean_sem(isnn) if isnn else '–'} | {paper_mean:.3f} ± {paper_sem:.3f} |"
        )
    return "\n".join(lines) + "\n"


_PAGE = """# A memoryless model's floor on the toy bags

Test return MSE of the least-squares additive predictor `R ≈ Σ_t f(s_t)` (f a polynomial in
the instance's two values, fitted on each repeat's training split), beside the Instance
Space NN runs of the same repeats (`runs/<task>/isnn/`) and the paper's Instance Space NN.
No model that scores each instance alone does much better than the fit on the same split:
where the paper's figure is below the fit, the gap is in the data, not in our training.
"""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="the training runs")
    parser.add_argument("--data", type=Path, default=Path("data"), help="where <task>.npz are")
    parser.add_argument("--degree", type=int, default=3, help="the polynomial's degree")
    parser.add_argument("--doc", type=Path, help="write the table into this page")
    args = parser.parse_args(argv)
    if args.degree < 1:
        parser.error("--degree must be at least 1")
    table = memoryless_table(args.runs, args.data, args.degree)
    print(table, end="")
    if args.doc:
        command = f"python -m experiments.memoryless_fit --runs {args.runs} --doc {args.doc}"
        body = f"From `{command}`:\n\n{table}"
        write_section(args.doc, "memoryless-fit", body, new_page=_PAGE)


if __name__ == "__main__":
    main()
