"""Where a reward model from few labels goes wrong: its per-step error by kind of step.

``python -m experiments.label_efficiency where --task key --seed 0`` trains the study's
ensemble (:func:`experiments.label_efficiency.study._train`: the same members, recipe, batch
size and validation labels) on the first n random return labels of the study's order at each
budget (by default 400 and 2,000, the return target's), and splits the test bags' steps by
what the oracle pays there. On Key, Charger and Timer a step pays only inside the treasure box,
and the hidden state decides what: nothing until the key is picked up (Key), the charge banked
so far (Charger), −1 for the first 50 steps and +1 after (Timer). So the kinds:

- *box, paid*: in the treasure box with a positive reward;
- *box, unpaid*: in the box with a reward of 0 (the hidden state says no: Key without the key,
  Charger with no charge yet);
- *box, penalised*: in the box with a negative reward (Timer's first 50 steps);
- *elsewhere*: outside the box (every reward 0).

For each kind: its steps, the mean predicted and true reward, the MSE, and its share of the
squared error over all test steps (label-scaled, as the study's fit). A model that has the
treasure box but not the hidden state predicts the box's average on every box step: too little
where paid, too much where unpaid. Records: ``runs/label_efficiency_where/<task>-s<seed>.json``
(a finished budget is skipped when the run is started again).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from benchmarks.report import cpu_name
from experiments.label_efficiency.study import TASKS, _train, _write, load_pool, random_returns
from spectator.tasks.nav_layout import TREASURE
from spectator.training.bags import Bags
from spectator.training.metrics import linear_correlation, predict_bags

__all__ = ["KINDS_OF_STEP", "OUT", "step_kinds", "where_run"]

OUT = Path("runs/label_efficiency_where")
BUDGETS = (400, 2000)
KINDS_OF_STEP = ("box, paid", "box, unpaid", "box, penalised", "elsewhere")


def step_kinds(bags: Bags) -> dict[str, NDArray[np.bool_]]:
    """Masks (N, T) of the bags' valid steps of each of :data:`KINDS_OF_STEP`."""
    assert bags.rewards is not None
    valid = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
    n, t, d = bags.observations.shape
    box = TREASURE.contains_batch(bags.observations.reshape(n * t, d)).reshape(n, t) & valid
    r = bags.rewards
    return {
        "box, paid": box & (r > 0),
        "box, unpaid": box & (r == 0),
        "box, penalised": box & (r < 0),
        "elsewhere": valid & ~box,
    }


def breakdown(pred: NDArray[np.float32], bags: Bags, scale: float) -> dict[str, Any]:
    """The per-step error of ``pred`` (N, T) on ``bags`` by kind of step, and the Pearson
    correlation over all valid steps."""
    assert bags.rewards is not None
    kinds = step_kinds(bags)
    valid = np.logical_or.reduce(list(kinds.values()))
    err = ((pred - bags.rewards) / scale) ** 2
    total = float(err[valid].sum())
    out: dict[str, Any] = {}
    for name, mask in kinds.items():
        steps = int(mask.sum())
        out[name] = (
            {
                "steps": steps,
                "mean_pred": float(pred[mask].mean() / scale),
                "mean_true": float(bags.rewards[mask].mean() / scale),
                "mse": float(err[mask].mean()),
                "error_share": float(err[mask].sum() / total) if total > 0 else 0.0,
            }
            if steps
            else {"steps": 0}
        )
    out["reward_pearson"] = linear_correlation(pred[valid] / scale, bags.rewards[valid] / scale)
    return out


def where_run(
    task: str,
    seed: int,
    budgets: tuple[int, ...] = BUDGETS,
    out: Path = OUT,
    data: Path = Path("data/le"),
    flip: float = 0.0,
    huber: float | None = 0.5,
    test_bags: int = 500,
    max_epochs: int | None = None,
) -> dict[str, Any]:
    """Trains and breaks down every budget of one task and seed not done yet; returns the
    record. ``flip`` is the labeller's noise (default 0: the oracle's own returns, so that
    what is left is the number of labels), ``huber`` the Huber return loss's threshold (the
    study's best arm by default; None: the squared error); a resume must match both."""
    if task not in TASKS:
        raise SystemExit(f"unknown task {task!r}: one of {', '.join(TASKS)}")
    torch.set_num_threads(1)
    pool = load_pool(task, data, test_bags)
    path = out / f"{task}-s{seed}.json"
    record: dict[str, Any] = (
        json.loads(path.read_text())
        if path.exists()
        else {"task": task, "seed": seed, "flip": flip, "huber": huber, "rounds": []}
    )
    if record["rounds"] and (record["flip"], record["huber"]) != (flip, huber):
        raise SystemExit(
            f"{path} was trained with flip {record['flip']} and Huber {record['huber']}, not "
            f"{flip} and {huber}: pass those, or another --out"
        )
    done = {r["labels"] for r in record["rounds"]}
    for n in sorted(set(budgets) - done):
        _, train, val, _ = random_returns(pool, seed, n, flip)
        start = time.perf_counter()
        models, _ = _train(
            task, train, val, None, seed, len(train), max_epochs=max_epochs, huber=huber
        )
        seconds = round(time.perf_counter() - start, 1)
        scale = float(models[0].config.label_scale)
        pred = np.mean([predict_bags(m, pool.test)[1] for m in models], axis=0)
        row = {
            "labels": n,
            **breakdown(pred, pool.test, scale),
            "seconds": seconds,
            "machine": cpu_name(),
            "torch": torch.__version__,
        }
        record["rounds"] = sorted(
            [r for r in record["rounds"] if r["labels"] != n] + [row], key=lambda r: r["labels"]
        )
        _write(path, record)
        print(f"{task} s{seed} n={n}: pearson {row['reward_pearson']:.3f} ({seconds:.0f} s)")
    return record
