"""One run of the label-efficiency study: a task, a label kind, a strategy, a seed.

``python -m experiments.label_efficiency run --task key --kind return --strategy queried
--seed 0`` trains a reward model at each budget of labels and scores its per-step fit on the
test bags, writing ``runs/label_efficiency/<task>/<kind>-<strategy>-s<seed>.json`` after each
budget (a finished budget is skipped when the run is started again).

**Data.** ``data/le/<task>.npz``: 6,000 random-policy bags (``spectator data generate <task>
-n 6000 -s 21 -o data/le/<task>.npz``), 500 of them (a permutation with seed 0) the test bags,
the other 5,500 the pool of stored, unlabelled episodes the labels are asked about.

**Labels.** The noisy oracle labellers of :mod:`experiments.label_efficiency.labellers`. A
budget of n labels is n returns, n ratings or n pairwise preferences. Every tenth label in the
order asked (the 10th, 20th, …) is a validation label, the rest training labels: the labels
a user has are all the labels there are. ``--flip 0`` asks the oracle itself (return labels
without noise); ``--clean C`` trains each budget twice, the second time without the labels the
first ensemble finds suspect (:func:`unsuspected`).

**Model.** An ensemble of :data:`MEMBERS` CSC members trained together
(:func:`~spectator.training.member_training.train_members`) on the labels alone, at the task's
CSC recipe with the batch size of a user task for that many training labels
(:func:`~spectator.training.recipes.label_batch_size`), retrained from scratch at each budget
(as ``spectator retrain`` does), scored as served: the mean of the members' per-step rewards.

**Strategies.** *random*: the first n of a random order of the pool's episodes (of its
untied-or-not distinct pairs for preferences), the same order at every budget. *queried*:
the first budget's labels are random ones (the same as *random*'s); after each budget, the
next budget's new labels are those ``GET /v1/queries`` would propose from the model just
trained (``service/labels/query_select.py``: the members' return std for an episode, their
Bradley–Terry disagreement for a pair, picked greedily with the diversity rule) among the
pool's episodes not yet labelled (pairs not yet compared).

**Fit.** On the test bags' steps, against the oracle's per-step rewards: Pearson and
Spearman correlation, MSE after the best affine map (label-scaled) and the plain reward MSE
(label-scaled; meaningful for return labels only, whose model serves the task's units).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from benchmarks.report import cpu_name
from experiments.label_efficiency.labellers import (
    FLIP,
    PreferenceLabeller,
    RatingLabeller,
    ReturnLabeller,
)
from spectator.models import EnsembleRewardModel, MILRewardModel, build_model, save_checkpoint
from spectator.service.labels.query_select import (
    candidate_pairs,
    descriptors,
    pair_scores,
    pick_episodes,
    pick_pairs,
    random_pairs,
    return_scores,
)
from spectator.tasks.registry import get_task
from spectator.training.bags import Bags
from spectator.training.ensembles import member_agreement, most_agreeing
from spectator.training.label_forms import FormLabels, LabelForms, Preferences, Ratings
from spectator.training.member_training import member_configs, train_members
from spectator.training.metrics import (
    affine_mse,
    linear_correlation,
    predict_bags,
    rank_correlation,
)
from spectator.training.recipes import label_batch_size, recipe_for
from spectator.training.runs import _model_config, dataset_bags

__all__ = [
    "BUDGETS",
    "KINDS",
    "MEMBERS",
    "STRATEGIES",
    "TASKS",
    "load_pool",
    "random_returns",
    "result_path",
    "run",
]

TASKS = ("key", "charger", "timer")
KINDS = ("return", "preference", "rating")
STRATEGIES = ("random", "queried")
BUDGETS = (50, 100, 200, 400, 1000, 2000)
MEMBERS = 3
#: Pool episodes the members' agreement is read on, when spare members train (``spare``).
AGREEMENT_BAGS = 1000
TEST_BAGS = 500
VAL_EVERY = 10
OUT = Path("runs/label_efficiency")

I64 = NDArray[np.int64]
F32 = NDArray[np.float32]
#: A pick of ``n`` new episodes to label: (members, pool, labelled pool indices, n) → indices.
EpisodeQuery = Callable[[list[MILRewardModel], Bags, I64, int], I64]


@dataclass(frozen=True)
class Pool:
    task: str
    pool: Bags
    test: Bags


def load_pool(task: str, data: Path = Path("data/le"), test_bags: int = TEST_BAGS) -> Pool:
    path = data / f"{task}.npz"
    if not path.exists():
        raise SystemExit(
            f"{path} not found: make it with `spectator data generate {task} -n 6000 -s 21 "
            f"-o {path}`"
        )
    bags, _ = dataset_bags(path)
    order = np.random.default_rng(0).permutation(len(bags))
    test, pool = np.sort(order[:test_bags]), np.sort(order[test_bags:])
    return Pool(task, bags.subset(pool), bags.subset(test))


def result_path(task: str, kind: str, strategy: str, seed: int, out: Path = OUT) -> Path:
    return out / task / f"{kind}-{strategy}-s{seed}.json"


def _split(n: int) -> tuple[I64, I64]:
    """Positions of the training and validation labels among the first ``n`` asked."""
    pos = np.arange(n)
    val = (pos % VAL_EVERY) == VAL_EVERY - 1
    return pos[~val], pos[val]


def _with_returns(bags: Bags, returns: NDArray[np.float32] | None) -> Bags:
    n = len(bags)
    if returns is None:
        return replace(bags, returns=np.full(n, np.nan, np.float32), has_return=np.zeros(n, bool))
    return replace(bags, returns=returns.astype(np.float32), has_return=np.ones(n, bool))


def _episode_split(
    pool: Bags, episodes: I64, kind: str, labeller: Any
) -> tuple[Bags, FormLabels | None]:
    """Bags of ``episodes`` (pool indices) with their labels, as one split."""
    bags = pool.subset(episodes)
    if kind == "return":
        return _with_returns(bags, labeller(episodes)), None
    ratings: Ratings = labeller(episodes)
    return _with_returns(bags, None), FormLabels(
        ratings=Ratings.of(np.arange(len(episodes)), ratings.level)
    )


def _pair_split(
    pool: Bags, pairs: I64, kind: str, labeller: PreferenceLabeller
) -> tuple[Bags, FormLabels | None]:
    """One split of preferences (``kind`` is ``"preference"``: the signature of
    :func:`_episode_split`)."""
    p = labeller(pairs[:, 0], pairs[:, 1])
    episodes = np.unique(pairs)
    bags = _with_returns(pool.subset(episodes), None)
    local = Preferences(np.searchsorted(episodes, p.a), np.searchsorted(episodes, p.b), p.outcome)
    return bags, FormLabels(preferences=local)


def _train(
    task: str,
    train: Bags,
    val: Bags,
    forms: LabelForms | None,
    seed: int,
    labels: int,
    max_epochs: int | None = None,
    forget_bias: float | None = None,
    spare: int = 0,
    pool: Bags | None = None,
    test: Bags | None = None,
    max_batch: int | None = None,
    members: int = MEMBERS,
    huber: float | None = None,
    clean: float | None = None,
    truth: tuple[F32, F32] | None = None,
) -> tuple[list[MILRewardModel], dict[str, Any]]:
    """The ensemble of one budget: ``members`` members, or, with ``spare``, that many more
    trained together with them and the ``members`` that agree most on ``pool``'s
    :data:`AGREEMENT_BAGS`-bag sample kept (:func:`~spectator.training.ensembles.most_agreeing`);
    then each member's own per-step Pearson on ``test`` is recorded too (``member_pearson``:
    scored after the pick, which never reads it). ``max_batch`` caps the batch size; ``huber``
    trains on the Huber return loss (``TrainConfig.return_huber``); ``clean`` trains twice: the
    labels the first ensemble finds suspect (:func:`suspect_labels`, at that many robust
    residual scales) are left out of the second, the one kept (``truth``: the training and
    validation bags' true returns, read only to record how many of the left-out labels were
    wrong)."""
    config = _model_config("csc", get_task(task), train)
    batch = label_batch_size(labels)
    recipe = recipe_for(
        task,
        "csc",
        batch_size=batch if max_batch is None else min(batch, max_batch),
        threads=1,
        max_epochs=max_epochs,
        forget_bias=forget_bias,
    )
    if huber is not None:
        recipe = replace(recipe, return_huber=huber)
    total = members + spare
    seeds = [seed * 100 + k for k in range(total)]

    def fit(train: Bags, val: Bags) -> tuple[list[MILRewardModel], list[Any]]:
        models = []
        for s in seeds:
            torch.manual_seed(s)
            models.append(build_model(config))
        results = train_members(
            models,
            [train] * total,
            [val] * total,
            member_configs(recipe, seeds),
            forms=None if forms is None else [forms] * total,
        )
        return models, results

    start = time.perf_counter()
    models, results = fit(train, val)
    info: dict[str, Any] = {}
    if clean is not None:
        assert truth is not None
        keep_train, keep_val, info["cleaned"] = suspect_labels(models, train, val, clean, truth)
        models, results = fit(train.subset(keep_train), val.subset(keep_val))
    info |= {
        "seconds": round(time.perf_counter() - start, 1),
        "batch_size": recipe.batch_size,
        "best_epochs": [r.best_epoch for r in results],
        "epochs_run": [r.epochs_run for r in results],
    }
    if spare:
        assert pool is not None
        agreement = member_agreement(models, agreement_sample(pool))
        kept = most_agreeing(agreement, members)
        info["kept"] = kept
        info["agreement"] = np.round(agreement, 4).tolist()
        if test is not None:
            scores = [_fit([m], test)["reward_pearson"] for m in models]
            info["member_pearson"] = [None if r is None else round(r, 4) for r in scores]
        models = [models[k] for k in kept]
    return models, info


#: The least residual scale :func:`suspect_labels` uses, as a fraction of the labels' std: an
#: ensemble that fits its labels almost exactly would otherwise find its hardest right labels
#: suspect.
SCALE_FLOOR = 0.05


def unsuspected(labels: F32, predicted: F32, cut: float) -> NDArray[np.bool_]:
    """Which labels to keep: those whose residual (label minus predicted return) is within
    ``cut`` robust scales of the median residual, the scale 1.4826 × the residuals' median
    absolute deviation (the std, were they normal), at least :data:`SCALE_FLOOR` × the labels'
    std."""
    residual = labels - predicted
    centre = float(np.median(residual))
    mad = float(np.median(np.abs(residual - centre)))
    scale = max(1.4826 * mad, SCALE_FLOOR * float(np.std(labels)))
    keep: NDArray[np.bool_] = np.abs(residual - centre) <= cut * scale
    return keep


def suspect_labels(
    models: list[MILRewardModel],
    train: Bags,
    val: Bags,
    cut: float,
    truth: tuple[F32, F32],
) -> tuple[I64, I64, dict[str, Any]]:
    """The training and validation labels to keep (:func:`unsuspected`, the members' mean
    predicted return the prediction, both splits' labels together): the kept positions of
    each split, and a record of how many were left out and how many of those (and of the
    kept) were wrong labels by ``truth``, the splits' true returns."""
    labels = np.concatenate([train.returns, val.returns])
    predicted = np.concatenate(
        [np.mean([predict_bags(m, split)[0] for m in models], axis=0) for split in (train, val)]
    )
    keep = unsuspected(labels, predicted, cut)
    wrong = ~np.isclose(labels, np.concatenate(truth), rtol=0, atol=1e-5)
    n = len(train)
    return (
        np.flatnonzero(keep[:n]).astype(np.int64),
        np.flatnonzero(keep[n:]).astype(np.int64),
        {
            "cut": cut,
            "left_out": int((~keep).sum()),
            "left_out_wrong": int((~keep & wrong).sum()),
            "kept_wrong": int((keep & wrong).sum()),
        },
    )


def agreement_sample(pool: Bags) -> Bags:
    """The pool's episodes the members' agreement is read on: :data:`AGREEMENT_BAGS` of them,
    the same at every budget (unlabelled or not: agreement needs no labels)."""
    n = min(AGREEMENT_BAGS, len(pool))
    return pool.subset(np.sort(np.random.default_rng(5).choice(len(pool), n, replace=False)))


def _fit(models: list[MILRewardModel], test: Bags) -> dict[str, float | None]:
    scale = float(models[0].config.label_scale)
    preds = [predict_bags(m, test) for m in models]
    rewards = np.mean([r for _, r in preds], axis=0)
    returns = np.mean([r for r, _ in preds], axis=0)
    mask = np.arange(test.observations.shape[1])[None, :] < test.lengths[:, None]
    assert test.rewards is not None
    pred, true = rewards[mask] / scale, test.rewards[mask] / scale
    member_std = np.std([r for r, _ in preds], axis=0, ddof=1) if len(preds) > 1 else None
    return {
        "reward_pearson": linear_correlation(pred, true),
        "reward_spearman": rank_correlation(pred, true),
        "reward_affine_mse": affine_mse(pred, true),
        "reward_mse": float(np.mean((pred - true) ** 2)),
        "return_mse": float(np.mean(((returns - test.returns) / scale) ** 2)),
        "return_spearman": rank_correlation(returns, test.returns),
        "mean_return_std": None if member_std is None else float(np.mean(member_std) / scale),
    }


def _views(
    models: list[MILRewardModel], bags: Bags
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Each member's predicted return (M, K) and mean hidden state (M, K·H) of ``bags``."""
    n, k = len(bags), len(models)
    h = models[0].hidden_size
    returns = np.zeros((n, k), np.float32)
    hidden = np.zeros((n, k * h), np.float32)
    for j, model in enumerate(models):
        model.eval()
        with torch.inference_mode():
            for start in range(0, n, 256):
                index = np.arange(start, min(start + 256, n))
                x, lengths, _ = bags.batch(index)
                out = model(x, lengths)
                returns[index, j] = out.returns.numpy()
                mean = out.hidden.sum(1).numpy() / lengths.numpy()[:, None].astype(np.float32)
                hidden[index, j * h : (j + 1) * h] = mean
    return returns, hidden


def _query_episodes(models: list[MILRewardModel], pool: Bags, labelled: I64, n: int) -> I64:
    candidates = np.setdiff1d(np.arange(len(pool)), labelled)
    returns, hidden = _views(models, pool.subset(candidates))
    picks = pick_episodes(return_scores(returns), descriptors(returns, hidden), n)
    return candidates[np.asarray(picks, np.int64)]


def _query_pairs(models: list[MILRewardModel], pool: Bags, compared: I64, n: int, seed: int) -> I64:
    returns, hidden = _views(models, pool)
    rng = np.random.default_rng([seed, 22, len(compared)])
    pairs = candidate_pairs(len(pool), compared, rng)
    picks = pick_pairs(pairs, pair_scores(returns, pairs), descriptors(returns, hidden), n)
    return pairs[np.asarray(picks, np.int64)]


def _labeller(kind: str, pool: Bags, seed: int, flip: float = FLIP) -> Any:
    returns = pool.returns
    if kind == "return":
        return ReturnLabeller(returns, seed, flip)
    if kind == "preference":
        return PreferenceLabeller(returns, seed)
    return RatingLabeller(returns, seed)


def _random_order(kind: str, pool: Bags, seed: int, n: int) -> I64:
    rng = np.random.default_rng([seed, 20])
    if kind == "preference":
        return np.asarray(random_pairs(len(pool), np.zeros((0, 2), np.int64), n, rng), np.int64)
    return rng.permutation(len(pool))[:n].astype(np.int64)


def random_returns(
    pool: Pool, seed: int, n: int, flip: float = FLIP
) -> tuple[I64, Bags, Bags, ReturnLabeller]:
    """The first ``n`` episodes of the study's random order for ``seed`` (pool indices), their
    training and validation splits with the return labeller's answers (noise ``flip``), and
    that labeller: what a random run of the study trains on at budget ``n``."""
    labeller: ReturnLabeller = _labeller("return", pool.pool, seed, flip)
    asked = _random_order("return", pool.pool, seed, n)
    train_pos, val_pos = _split(n)
    train, _ = _episode_split(pool.pool, asked[train_pos], "return", labeller)
    val, _ = _episode_split(pool.pool, asked[val_pos], "return", labeller)
    return asked, train, val, labeller


def _write(path: Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, path)


def run(
    task: str,
    kind: str,
    strategy: str,
    seed: int,
    budgets: tuple[int, ...] = BUDGETS,
    out: Path = OUT,
    data: Path = Path("data/le"),
    save: tuple[int, ...] = (),
    test_bags: int = TEST_BAGS,
    max_epochs: int | None = None,
    query: EpisodeQuery | None = None,
    forget_bias: float | None = None,
    spare: int = 0,
    max_batch: int | None = None,
    members: int = MEMBERS,
    huber: float | None = None,
    flip: float = FLIP,
    clean: float | None = None,
) -> dict[str, Any]:
    """Trains and scores every budget of one run not done yet; returns its record. The
    ensembles of the budgets in ``save`` are written as served checkpoints, to
    ``<out>/<task>/models/<kind>-<strategy>-s<seed>-n<budget>/model.safetensors``.
    ``test_bags`` cuts a run down for tests, ``max_epochs`` replaces the recipe's epoch limit
    (and so its learning-rate schedule's length; recorded, a resume must match);
    ``query`` replaces the queried strategy's pick of episodes (the served rule by default:
    experiments/label_efficiency/variants.py passes its others); ``forget_bias`` starts the
    members' LSTMs from that forget-gate bias (``TrainConfig.forget_bias``; the recipe's by
    default), recorded in the run's record, which a resumed run must match; ``spare`` trains
    that many members more at each budget and keeps the :data:`MEMBERS` that agree most on the
    pool (recorded likewise, with each budget's ``kept`` members and agreement matrix);
    ``max_batch`` caps each budget's batch size (:func:`label_batch_size`'s; recorded
    likewise); ``members`` is the ensemble's size (recorded; a resume must match); ``huber``
    trains on the Huber return loss at that threshold (``TrainConfig.return_huber``; recorded
    likewise); ``flip`` is the return labeller's noise (the fraction of labels that are another
    episode's return: 0.1, the paper's, by default; 0 asks the oracle itself; recorded
    likewise); ``clean`` retrains each budget without the labels its first ensemble finds
    suspect (:func:`suspect_labels` at that cut; return labels only; recorded likewise)."""
    if kind not in KINDS or strategy not in STRATEGIES or task not in TASKS:
        raise SystemExit(f"unknown task/kind/strategy {task!r}/{kind!r}/{strategy!r}")
    torch.set_num_threads(1)
    pool = load_pool(task, data, test_bags)
    path = result_path(task, kind, strategy, seed, out)
    record: dict[str, Any] = (
        json.loads(path.read_text())
        if path.exists()
        else {
            "task": task,
            "kind": kind,
            "strategy": strategy,
            "seed": seed,
            "members": members,
            "rounds": [],
            "asked": [],
        }
    )
    if members < 1:
        raise SystemExit(f"--members must be at least 1, got {members}")
    if max_batch is not None and max_batch < 1:
        raise SystemExit(f"--max-batch must be at least 1, got {max_batch}")
    if huber is not None and not huber > 0:
        raise SystemExit(f"--huber must be positive, got {huber}")
    if max_epochs is not None and max_epochs < 1:
        raise SystemExit(f"--max-epochs must be at least 1, got {max_epochs}")
    if not 0 <= flip <= 1:
        raise SystemExit(f"--flip must be between 0 and 1, got {flip}")
    if clean is not None and not clean > 0:
        raise SystemExit(f"--clean must be positive, got {clean}")
    if clean is not None and kind != "return":
        raise SystemExit("--clean leaves out suspect return labels: it needs --kind return")
    if flip != FLIP and kind != "return":
        raise SystemExit("--flip is the return labeller's noise: it needs --kind return")
    # The settings a record holds, with what an older record lacking one was trained with and
    # how a mismatch reads: a resumed run must match every one.
    settings: tuple[tuple[str, Any, Any, str], ...] = (
        ("forget_bias", forget_bias, None, "forget bias {}"),
        ("spare", spare, 0, "{} spare members"),
        ("members", members, MEMBERS, "{} members"),
        ("max_batch", max_batch, None, "batch sizes capped at {}"),
        ("huber", huber, None, "a Huber return loss at {}"),
        ("max_epochs", max_epochs, None, "at most {} epochs"),
        ("flip", flip, FLIP, "return-label noise {}"),
        ("clean", clean, None, "suspect labels left out at {}"),
    )
    for key, value, default, words in settings:
        was = record.get(key, default)
        if record["rounds"] and was != value:
            raise SystemExit(
                f"{path} was trained with {words.format(was)}, not {value}: pass that, or "
                "another --out"
            )
        if value == default and key != "members":  # written only where not the default
            record.pop(key, None)
        else:
            record[key] = value
    labeller = _labeller(kind, pool.pool, seed, flip)
    if kind == "preference":
        record["labeller"] = {"beta": labeller.beta, "temperature": labeller.temperature}
    elif kind == "rating":
        record["labeller"] = {"thresholds": labeller.thresholds.tolist(), "noise": 0.1}
    else:
        record["labeller"] = {"flip": labeller.flip}
    done = {r["labels"] for r in record["rounds"]}
    order = _random_order(kind, pool.pool, seed, max(budgets))
    if not record["asked"]:
        record["asked"] = order[: budgets[0]].tolist()
    for n in budgets:
        if n in done and n not in save:
            continue
        if strategy == "random":
            if n > len(order):
                order = _random_order(kind, pool.pool, seed, n)
            asked = order[:n]
        else:
            asked = np.asarray(record["asked"], np.int64)
            if len(asked) < n:
                raise SystemExit(f"{path}: {len(asked)} labels asked before budget {n}")
            asked = asked[:n]
        train_pos, val_pos = _split(n)
        split = _pair_split if kind == "preference" else _episode_split
        train, train_forms = split(pool.pool, asked[train_pos], kind, labeller)
        val, val_forms = split(pool.pool, asked[val_pos], kind, labeller)
        forms = (
            None
            if train_forms is None or val_forms is None
            else LabelForms(train=train_forms, val=val_forms)
        )
        models, info = _train(
            task,
            train,
            val,
            forms,
            seed,
            len(train_pos),
            max_epochs,
            forget_bias,
            spare,
            pool.pool,
            pool.test,
            max_batch,
            members,
            huber,
            clean,
            None
            if clean is None
            else (pool.pool.returns[asked[train_pos]], pool.pool.returns[asked[val_pos]]),
        )
        fit = _fit(models, pool.test)
        # the machine: the same settings repeat exactly on one CPU model, not across them
        row = {"labels": n, **fit, **info, "machine": cpu_name(), "torch": torch.__version__}
        if n in save:
            folder = out / task / "models" / f"{kind}-{strategy}-s{seed}-n{n}"
            save_checkpoint(
                EnsembleRewardModel(models),
                folder / "model.safetensors",
                task=task,
                variant="le",
                training={"labels": n, "kind": kind, "strategy": strategy, "seed": seed},
                metrics=fit,
            )
        if kind == "preference":
            row["label_error"] = labeller.error_rate(asked[:, 0], asked[:, 1])
        elif kind == "rating":
            row["label_error"] = labeller.error_rate(asked)
        ladder = sorted({*budgets, *BUDGETS})
        later = [b for b in ladder if b > n]
        if strategy == "queried" and later:  # the next rung's picks, even past this call's budgets
            start = time.perf_counter()
            new = later[0] - n
            if kind == "preference":
                picks = _query_pairs(models, pool.pool, asked, new, seed)
            else:
                picks = (query or _query_episodes)(models, pool.pool, asked, new)
            record["asked"] = np.concatenate([asked, picks]).tolist()
            row["query_seconds"] = round(time.perf_counter() - start, 1)
        record["rounds"] = [r for r in record["rounds"] if r["labels"] != n] + [row]
        record["rounds"].sort(key=lambda r: r["labels"])
        _write(path, record)
        print(
            f"{task} {kind} {strategy} s{seed} n={n}: pearson {fit['reward_pearson']:.3f} "
            f"reward mse {fit['reward_mse']:.4g} ({info['seconds']:.0f} s)",
            flush=True,
        )
    return record
