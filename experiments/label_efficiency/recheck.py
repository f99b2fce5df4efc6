"""Which labels to re-check: how many wrong return labels a model's residuals point at.

``python -m experiments.label_efficiency recheck --task key --seed 0`` trains the study's
ensemble (:func:`experiments.label_efficiency.study._train`, the Huber loss at 0.5) on the
first 400 random labels of the study's order from its noisy labeller (a tenth of the labels
another episode's return), then ranks those 400 labels (training and validation together) as a
re-check queue would, and counts the wrong labels among the first k:

- *residual*: by |label − the members' mean predicted return|;
- *residual ÷ spread*: by that residual over √(std² + (0.05 · the labels' std)²), the std the
  members' predicted returns' (a label far from a prediction the members agree on first).

A wrong label whose return happens to be close to the right one (another episode's, with about
the same return) does little harm and cannot be told apart; *far* wrong labels are those more
than half the labels' std from the truth. Records:
``runs/label_efficiency_recheck/<task>-s<seed>.json`` (done runs are skipped).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from benchmarks.report import cpu_name
from experiments.label_efficiency.study import TASKS, _train, _write, load_pool, random_returns
from spectator.training.metrics import predict_bags

__all__ = ["FAR", "OUT", "RANKINGS", "TOP", "recheck_run", "wrong_at"]

OUT = Path("runs/label_efficiency_recheck")
#: The labels re-checked, as fractions of all the labels.
TOP = (0.05, 0.1, 0.2)
#: A wrong label is far when it is more than this many labels' stds from the truth.
FAR = 0.5
RANKINGS = ("residual", "residual ÷ spread")


def wrong_at(score: NDArray[np.float64], wrong: NDArray[np.bool_], k: int) -> int:
    """How many of the ``k`` highest-``score`` labels are ``wrong`` (ties broken by
    position)."""
    order = np.argsort(-score, kind="stable")
    return int(wrong[order[:k]].sum())


def recheck_run(
    task: str,
    seed: int,
    labels: int = 400,
    out: Path = OUT,
    data: Path = Path("data/le"),
    test_bags: int = 500,
    max_epochs: int | None = None,
) -> dict[str, Any]:
    """Trains, ranks and counts one task and seed (skipped where its record exists);
    returns the record."""
    if task not in TASKS:
        raise SystemExit(f"unknown task {task!r}: one of {', '.join(TASKS)}")
    path = out / f"{task}-s{seed}.json"
    if path.exists():
        record: dict[str, Any] = json.loads(path.read_text())
        if record["labels"] != labels:
            raise SystemExit(f"{path} ranked {record['labels']} labels, not {labels}")
        return record
    torch.set_num_threads(1)
    pool = load_pool(task, data, test_bags)
    asked, train, val, labeller = random_returns(pool, seed, labels)
    models, _ = _train(task, train, val, None, seed, len(train), max_epochs, huber=0.5)
    bags = pool.pool.subset(asked)
    given, truth = labeller(asked).astype(np.float64), pool.pool.returns[asked].astype(np.float64)
    spread = float(np.std(given))
    wrong = ~np.isclose(given, truth, rtol=0, atol=1e-5)
    far = np.abs(given - truth) > FAR * spread
    predicted = np.array([predict_bags(m, bags)[0] for m in models], np.float64)
    residual = np.abs(given - predicted.mean(0))
    std = predicted.std(0, ddof=1) if len(models) > 1 else np.zeros(labels)
    scores = {
        "residual": residual,
        "residual ÷ spread": residual / np.sqrt(std**2 + (0.05 * spread) ** 2),
    }
    record = {
        "task": task,
        "seed": seed,
        "labels": labels,
        "wrong": int(wrong.sum()),
        "far_wrong": int(far.sum()),
        "top": {
            name: {
                str(k): {"wrong": wrong_at(score, wrong, k), "far_wrong": wrong_at(score, far, k)}
                for k in (round(f * labels) for f in TOP)
            }
            for name, score in scores.items()
        },
        "machine": cpu_name(),
        "torch": torch.__version__,
    }
    _write(path, record)
    print(f"{task} s{seed}: {record['wrong']} wrong labels, {record['far_wrong']} far", flush=True)
    return record
