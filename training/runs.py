"""One training run end to end, and where its files go.

Holds :class:`RunSpec`, :class:`RunData`, :func:`run_dir`, :func:`run_status` and
:func:`train_run`. A run is (task, architecture, repeat): repeat ``k`` uses split seed ``k``
(80/10/10) and torch/numpy seed ``seed + k``, so a rerun reproduces it. A run from stored labels
(:class:`RunData`, made by :mod:`spectator.training.label_runs`) comes already split, by a hash
of each episode's id, the same for every repeat, and with its model's configuration. A recipe
with ``restarts`` > 1 trains that many independent starts per run (start j with seed
``seed + k + j ·`` :data:`RESTART_SEED_STRIDE`, on the same split) and keeps the one with the
lowest validation loss (the validation return MSE, or with label forms the early-stopping
criterion of :mod:`spectator.training.mil_training`). Its directory holds
``model.safetensors`` (metrics in the metadata), ``metrics.json`` (written last, atomically,
after every start) and ``history.json`` (loss per epoch of the kept start).

A run is finished when its ``metrics.json`` records as many starts as the recipe asks
(:func:`run_status`), so reruns skip it. A run with fewer (interrupted between starts, or
trained before its recipe asked for more) is *extended*: the missing starts train and the
best of all is kept; start 0 of a multi-start run is the one-start run, so none is wasted.
A finished run trained under another recipe (other than in ``restarts``) is left alone.

A run from stored labels may also hold preferences and ratings (:attr:`RunData.forms`): they
train beside the returns, the checkpoint's ``training.label_forms`` records their learnt
parameters, and ``metrics.json`` adds, per split, the scale-free fit of the per-step rewards
where true rewards are known (``*_reward_spearman``, ``*_reward_pearson``,
``*_reward_affine_mse``: :func:`~spectator.training.metrics.evaluate_fit`), the rank correlation
of predicted with labelled returns (``*_return_spearman``) and the held-out pairwise accuracy
(``*_pair_accuracy``) and rating accuracy (``*_rating_accuracy``); a figure without labels
to score it is ``null``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.models import (
    MILRewardModel,
    ModelConfig,
    build_model,
    fit_minmax,
    fit_zscore,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from spectator.models.config import Architecture
from spectator.tasks.registry import TaskSpec, get_task
from spectator.training.bags import Bags
from spectator.training.datasets import code_revision, load_dataset, split_indices
from spectator.training.label_forms import FormHead, LabelForms, evaluate_forms
from spectator.training.member_training import MemberEpoch, train_members
from spectator.training.metrics import evaluate_bags, evaluate_fit
from spectator.training.mil_training import EpochLog, TrainConfig, TrainResult, train_model

__all__ = [
    "RECIPE_FIELDS",
    "RunData",
    "RunSpec",
    "RunStatus",
    "dataset_bags",
    "permute_labels",
    "run_dir",
    "run_status",
    "train_run",
    "train_runs",
    "write_json",
]


@dataclass(frozen=True)
class RunSpec:
    task: str
    arch: Architecture
    repeat: int
    data: Path
    out: Path
    train: TrainConfig
    label_noise: float = 0.0
    #: The dataset split's seed; None: the repeat's own (``repeat``). Members of one
    #: ensemble share one.
    split_seed: int | None = None

    @property
    def split(self) -> int:
        """The seed of this run's dataset split."""
        return self.repeat if self.split_seed is None else self.split_seed


@dataclass(frozen=True)
class RunData:
    """A run's bags already split, and its model's configuration (normaliser fitted on
    ``train``): what :func:`train_run` uses instead of the dataset's seeded split and the
    task's preset, for a run from stored labels.

    Attributes:
        train, val, test: the splits.
        model_config: the model to build.
        dataset: what the checkpoint records as its dataset (the label store's URL).
        record: metrics.json's ``data`` (label counts, split rule, fingerprint).
        forms: preferences and ratings over the splits' bags, if any.
        train_labels: the training labels of the most numerous kind, which size a user task's
            batch (``None``: the training bags).
    """

    train: Bags
    val: Bags
    test: Bags
    model_config: ModelConfig
    dataset: str
    record: dict[str, Any]
    forms: LabelForms | None = None
    train_labels: int | None = None


def run_dir(out: Path, task: str, arch: str, repeat: int, label_noise: float = 0.0) -> Path:
    leaf = f"r{repeat:02d}" if label_noise == 0 else f"noise{label_noise:g}/r{repeat:02d}"
    return out / task / arch / leaf


#: The fields of a recipe that decide what a run learns: all of :class:`TrainConfig` but the
#: seed, ``restarts`` (what an extension changes) and ``threads``.
RECIPE_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(TrainConfig) if f.name not in {"seed", "restarts", "threads"}
)


@dataclass(frozen=True)
class RunStatus:
    """How far a run's directory is: ``starts_done`` of the ``starts_wanted`` its recipe asks.

    ``other_recipe`` says how the recipe the run was trained with differs from the one asked
    for (beyond ``restarts``), or is ``None``; such a run counts as finished and is kept.
    """

    starts_done: int
    starts_wanted: int
    other_recipe: str | None = None

    @property
    def finished(self) -> bool:
        return self.other_recipe is not None or self.starts_done >= self.starts_wanted


def _finite(value: float | None) -> float | None:
    """``value``, or ``None`` for NaN (a return MSE without return labels) and infinities."""
    return value if value is not None and math.isfinite(value) else None


def _recorded_starts(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    """The starts a run's ``metrics.json`` records (a one-start run lists none itself)."""
    if "starts" in metrics:
        return list(metrics["starts"])
    return [
        {
            "seed": metrics["seed"],
            "best_val_return_mse": metrics["val_return_mse"],
            "best_val_loss": metrics.get("val_loss", metrics["val_return_mse"]),
            "best_epoch": metrics["best_epoch"],
            "epochs_run": metrics["epochs_run"],
            "seconds": metrics["train_seconds"],
            "test_return_mse": metrics["test_return_mse"],
            "test_reward_mse": metrics["test_reward_mse"],
        }
    ]


def _recipe_difference(trained: dict[str, Any], recipe: TrainConfig) -> str | None:
    """How the recipe in a checkpoint's metadata differs from ``recipe``, or ``None``."""
    wanted = recipe.as_dict()
    differ = [
        f"{key} {trained.get(key)!r} (asked {wanted[key]!r})"
        for key in RECIPE_FIELDS
        if trained.get(key, wanted[key]) != wanted[key]
    ]
    return ", ".join(differ) or None


def run_status(spec: RunSpec) -> RunStatus:
    """Where ``spec``'s run stands: starts done, starts its recipe asks, recipe mismatch.

    A run is finished when its ``metrics.json`` and its weights are there: the repository
    keeps the metrics of its runs but not their weights, so a fresh clone's sweep trains
    them again (and rewrites the metrics) instead of skipping runs it cannot ship.
    """
    folder = run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise)
    wanted = max(spec.train.restarts, 1)
    done = folder / "metrics.json"
    if not done.exists() or not (folder / "model.safetensors").exists():
        return RunStatus(0, wanted)
    recorded = json.loads(done.read_text())
    split = recorded.get("split_seed")
    if split is not None and split != spec.split:
        raise ValueError(
            f"{folder} was trained on split {split}, not split {spec.split}: give runs on "
            "another split (--split-seed) their own --out"
        )
    starts = _recorded_starts(recorded)
    if len(starts) >= wanted:
        return RunStatus(len(starts), wanted)
    trained = read_checkpoint(folder / "model.safetensors", verify=False).metadata["training"]
    return RunStatus(len(starts), wanted, _recipe_difference(trained, spec.train))


def permute_labels(returns: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Label noise of the paper's §4.4: a ``fraction`` of the bags swap labels among themselves.

    The chosen bags' returns are shuffled (a derangement is not enforced, as in a random
    permutation); the rest keep theirs.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"label noise must be a fraction in [0, 1], got {fraction}")
    noisy = returns.copy()
    chosen = rng.choice(len(returns), size=round(fraction * len(returns)), replace=False)
    noisy[chosen] = returns[rng.permutation(chosen)]
    return noisy


def write_json(path: Path, data: Any) -> None:
    """Writes JSON atomically (temp file + rename), so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)


def dataset_bags(path: Path) -> tuple[Bags, dict[str, Any]]:
    """The dataset at ``path`` as :class:`Bags`, with its sidecar metadata."""
    ds = load_dataset(path)
    bags = Bags(
        np.asarray(ds.observations, np.float32),
        np.asarray(ds.lengths, np.int64),
        np.asarray(ds.returns, np.float32),
        np.asarray(ds.rewards, np.float32),
    )
    return bags, dict(ds.metadata)


def train_run(
    spec: RunSpec,
    *,
    bags: Bags | None = None,
    data_meta: dict[str, Any] | None = None,
    data: RunData | None = None,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
) -> dict[str, Any]:
    """Trains, evaluates and saves one run; returns its metrics.

    The bags are ``data``'s (already split) when given, else ``bags`` (or ``spec.data``'s
    dataset) split with the repeat's seed. A finished run (:func:`run_status`) is read back,
    not retrained; a run with fewer starts than its recipe asks is extended with the missing
    ones.
    """
    folder = run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise)
    status = run_status(spec)
    if status.finished:
        metrics: dict[str, Any] = json.loads((folder / "metrics.json").read_text())
        return metrics
    if data is not None:
        run = _prepare_label_run(spec, folder, data)
    else:
        if bags is None:
            bags, data_meta = dataset_bags(spec.data)
        run = _prepare_run(spec, folder, bags, data_meta or {})
    kept, starts = _read_run(folder, spec.train) if status.starts_done else (None, [])
    metrics = {}
    for k in range(len(starts), status.starts_wanted):
        kept = _train_start(
            run.model_config,
            run.train,
            run.val,
            run.test,
            spec.train,
            spec.train.seed + spec.repeat,
            k,
            kept,
            starts,
            on_epoch,
            run.forms,
        )
        metrics = _save_run(run, kept, starts)
    return metrics


@dataclass(frozen=True)
class _Run:
    """What stays fixed while a run's starts train: its folder, splits and model config."""

    spec: RunSpec
    folder: Path
    data_meta: dict[str, Any]
    label_scale: float
    model_config: ModelConfig
    train: Bags
    val: Bags
    test: Bags
    code_revision: str  # the commit, with "+dirty" for uncommitted changes
    split_seed: int | None = None  # None: the labels' hash split
    dataset: str = ""
    data_record: dict[str, Any] | None = None
    forms: LabelForms | None = None


def _split_run(spec: RunSpec, bags: Bags) -> tuple[Bags, Bags, Bags]:
    """The run's 80/10/10 split (seed ``spec.split``), its label noise applied."""
    train_idx, val_idx, test_idx = split_indices(len(bags), seed=spec.split)
    return _with_noise(spec, bags.subset(train_idx), bags.subset(val_idx), bags.subset(test_idx))


def _with_noise(spec: RunSpec, train: Bags, val: Bags, test: Bags) -> tuple[Bags, Bags, Bags]:
    """The splits with ``spec.label_noise`` applied to the training and validation labels."""
    if spec.label_noise > 0:
        # Training and validation labels are noisy (all a user would have); the test split
        # is scored against the oracle's true rewards and returns. Only returns are permuted
        # (among the bags that have one).
        noise_rng = np.random.default_rng([spec.repeat, 1_000_003])
        train, val = (_permuted(b, spec.label_noise, noise_rng) for b in (train, val))
    return train, val, test


def _permuted(bags: Bags, fraction: float, rng: np.random.Generator) -> Bags:
    if bags.has_return is None:
        return replace(bags, returns=permute_labels(bags.returns, fraction, rng))
    have = bags.return_index()
    returns = bags.returns.copy()
    returns[have] = permute_labels(bags.returns[have], fraction, rng)
    return replace(bags, returns=returns)


def _model_config(arch: Architecture, task: TaskSpec, train: Bags) -> ModelConfig:
    """The task's preset for ``arch``, its normaliser fitted on the training split."""
    fit = fit_minmax if task.normaliser == "minmax" else fit_zscore
    return ModelConfig.from_preset(
        arch,
        task.preset,
        obs_dim=len(task.obs_names),
        obs_names=tuple(task.obs_names),
        normaliser=fit(train.valid_steps()),
        label_scale=task.label_scale,
    )


def _prepare_run(spec: RunSpec, folder: Path, bags: Bags, data_meta: dict[str, Any]) -> _Run:
    task = get_task(spec.task)
    train, val, test = _split_run(spec, bags)
    config = _model_config(spec.arch, task, train)
    revision, dirty = code_revision()
    return _Run(
        spec=spec,
        folder=folder,
        data_meta=data_meta,
        label_scale=task.label_scale,
        model_config=config,
        train=train,
        val=val,
        test=test,
        code_revision=revision + ("+dirty" if dirty else ""),
        split_seed=spec.split,
        dataset=str(spec.data),
    )


def _prepare_label_run(spec: RunSpec, folder: Path, data: RunData) -> _Run:
    train, val, test = _with_noise(spec, data.train, data.val, data.test)
    revision, dirty = code_revision()
    return _Run(
        spec=spec,
        folder=folder,
        data_meta={},
        label_scale=data.model_config.label_scale,
        model_config=data.model_config,
        train=train,
        val=val,
        test=test,
        code_revision=revision + ("+dirty" if dirty else ""),
        split_seed=None,
        dataset=data.dataset,
        data_record=data.record,
        forms=data.forms,
    )


def _run_metrics(run: _Run, kept: _Start, starts: list[dict[str, Any]]) -> dict[str, Any]:
    """``metrics.json`` of a run whose kept start is ``kept`` (of ``starts``)."""
    spec, (model, train_config, result) = run.spec, kept
    val_m, test_m = evaluate_bags(model, run.val), evaluate_bags(model, run.test)
    metrics: dict[str, Any] = {
        "task": spec.task,
        "arch": spec.arch,
        "repeat": spec.repeat,
        "seed": train_config.seed,
        "split_seed": run.split_seed,
        "label_noise": spec.label_noise,
        "val_return_mse": _finite(val_m.return_mse),
        "val_reward_mse": val_m.reward_mse,
        "test_return_mse": _finite(test_m.return_mse),
        "test_reward_mse": test_m.reward_mse,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "train_seconds": round(sum(start["seconds"] for start in starts), 2),
        "units": f"label-scaled (returns and rewards ÷ {run.label_scale:g})",
        "bags": {"train": len(run.train), "val": len(run.val), "test": len(run.test)},
        "code_revision": run.code_revision,
    }
    if run.forms is not None:
        metrics.update(_form_metrics(run, model, result))
    if run.data_record is not None:
        metrics["data"] = run.data_record
    if len(starts) > 1:
        metrics["starts"] = starts  # the kept one is the start whose seed is metrics' "seed"
    return metrics


def _form_metrics(run: _Run, model: MILRewardModel, result: TrainResult) -> dict[str, Any]:
    """The figures of a run with label forms (module docstring), by split."""
    assert run.forms is not None
    head = None
    if result.label_forms is not None and "rating_thresholds" in result.label_forms:
        head = _head_of(result.label_forms)
    out: dict[str, Any] = {"val_loss": _finite(result.best_val_loss)}
    for name, bags, labels in (
        ("val", run.val, run.forms.val),
        ("test", run.test, run.forms.test),
    ):
        fit = evaluate_fit(model, bags)
        scored = evaluate_forms(model, bags, labels, head)
        out[f"{name}_reward_spearman"] = fit.reward_spearman
        out[f"{name}_reward_pearson"] = fit.reward_pearson
        out[f"{name}_reward_affine_mse"] = fit.reward_affine_mse
        out[f"{name}_return_spearman"] = fit.return_spearman
        out[f"{name}_pair_accuracy"] = scored["pair_accuracy"]
        out[f"{name}_rating_accuracy"] = scored["rating_accuracy"]
    out["label_forms"] = result.label_forms
    return out


def _head_of(state: dict[str, Any]) -> FormHead:
    """A rating head holding the thresholds and scale a run's ``label_forms`` records."""
    return FormHead(
        levels=int(state["rating_levels"]),
        preferences=False,
        thresholds=state["rating_thresholds"],
        rating_scale=float(state["rating_scale"]),
    )


def _save_run(
    run: _Run, kept: _Start, starts: list[dict[str, Any]], *, trained_with: int = 1
) -> dict[str, Any]:
    """Writes the kept start's checkpoint, ``history.json`` and, last, ``metrics.json``."""
    spec, (model, train_config, result) = run.spec, kept
    metrics = _run_metrics(run, kept, starts)
    if trained_with > 1:
        # Trained together: the starts' times overlap, so the run took as long as its last.
        metrics["trained_with"] = trained_with
        metrics["train_seconds"] = round(max(start["seconds"] for start in starts), 2)
    save_checkpoint(
        model,
        run.folder / "model.safetensors",
        task=spec.task,
        training={
            **train_config.as_dict(),
            "restarts": len(starts),
            "dataset": run.dataset,
            "dataset_config": run.data_meta.get("config"),
            "split_seed": run.split_seed,
            **({} if run.data_record is None else {"data": run.data_record}),
            **({} if result.label_forms is None else {"label_forms": result.label_forms}),
            "label_noise": spec.label_noise,
            "code_revision": run.code_revision,
        },
        seed=train_config.seed,
        metrics={k: v for k, v in metrics.items() if k.endswith(("_mse", "_loss"))},
    )
    history = [
        {"epoch": h.epoch, "train_loss": h.train_loss, "val_return_mse": _finite(h.val_return_mse)}
        | ({} if math.isnan(h.val_loss) else {"val_loss": _finite(h.val_loss)})
        for h in result.history
    ]
    write_json(run.folder / "history.json", history)
    write_json(run.folder / "metrics.json", metrics)
    return metrics


#: Start k > 0 of a run trains with seed ``seed + k * RESTART_SEED_STRIDE``, far from the
#: seeds of the other repeats (``seed + repeat``), so no two starts of a sweep share one.
RESTART_SEED_STRIDE = 100_003


_Start = tuple[MILRewardModel, TrainConfig, TrainResult]


def _read_run(folder: Path, recipe: TrainConfig) -> tuple[_Start, list[dict[str, Any]]]:
    """The kept start of an unfinished run (model, its config, result) and its start records."""
    metrics = json.loads((folder / "metrics.json").read_text())
    checkpoint = load_checkpoint(folder / "model.safetensors")
    model = checkpoint.model

    def number(value: float | None) -> float:
        return math.nan if value is None else float(value)

    history = [
        EpochLog(
            h["epoch"],
            h["train_loss"],
            number(h["val_return_mse"]),
            0.0,
            number(h.get("val_loss")),
        )
        for h in json.loads((folder / "history.json").read_text())
    ]
    starts = _recorded_starts(metrics)
    kept = next(s for s in starts if s["seed"] == metrics["seed"])
    result = TrainResult(
        best_epoch=kept["best_epoch"],
        best_val_return_mse=number(kept["best_val_return_mse"]),
        epochs_run=kept["epochs_run"],
        seconds=kept["seconds"],
        history=history,
        best_val_loss=number(kept.get("best_val_loss", kept["best_val_return_mse"])),
        label_forms=checkpoint.metadata.get("training", {}).get("label_forms"),
    )
    return (model, replace(recipe, seed=metrics["seed"]), result), starts


def _start_record(
    model: MILRewardModel, seed: int, result: TrainResult, test: Bags
) -> dict[str, Any]:
    """What ``metrics.json`` lists of one start (its test figures with it)."""
    scored = evaluate_bags(model, test)
    return {
        "seed": seed,
        "best_val_return_mse": _finite(result.best_val_return_mse),
        "best_val_loss": _finite(result.best_val_loss),
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "seconds": round(result.seconds, 2),
        # Reported, never used to choose: start 0 alone is the one-start run's figure.
        "test_return_mse": _finite(scored.return_mse),
        "test_reward_mse": scored.reward_mse,
    }


def _train_start(
    config: ModelConfig,
    train: Bags,
    val: Bags,
    test: Bags,
    recipe: TrainConfig,
    seed: int,
    k: int,
    kept: _Start | None,
    starts: list[dict[str, Any]],
    on_epoch: Callable[[EpochLog, TrainResult], None] | None,
    forms: LabelForms | None = None,
) -> _Start:
    """Trains start ``k`` of a run (seed ``seed + k ·`` :data:`RESTART_SEED_STRIDE`).

    Appends its record (test MSEs included) to ``starts`` and returns whichever of it and
    ``kept`` has the lower validation return MSE. Start 0 is the one-start run with ``seed``.
    """
    start_seed = seed + k * RESTART_SEED_STRIDE
    torch.manual_seed(start_seed)
    model = build_model(config)
    start_config = replace(recipe, seed=start_seed)
    result = train_model(model, train, val, start_config, forms=forms, on_epoch=on_epoch)
    starts.append(_start_record(model, start_seed, result, test))
    if kept is None or result.criterion < kept[2].criterion:
        return model, start_config, result
    return kept


def train_runs(
    specs: list[RunSpec],
    *,
    bags: Bags | None = None,
    data_meta: dict[str, Any] | None = None,
    data: RunData | None = None,
    on_epoch: Callable[[MemberEpoch], None] | None = None,
) -> list[dict[str, Any]]:
    """Trains several runs (the repeats of one task and architecture) as one batched model.

    Every start of every fresh run is a member of one :func:`train_members` call: each with
    its run's split, its own seed (start ``j`` of repeat ``k``: ``seed + k + j ·``
    :data:`RESTART_SEED_STRIDE`, as :func:`train_run` would use) and its own early stopping;
    each run then keeps its best start and is saved as :func:`train_run` saves it, so the
    records are the same. Finished runs are read back; a run with some starts done is
    extended alone (:func:`train_run`). Each start's ``seconds`` is the shared wall time until
    that member stopped; ``metrics.json`` adds ``trained_with`` (how many members trained
    together).
    """
    metrics: dict[int, dict[str, Any]] = {}
    fresh: list[tuple[int, RunSpec, Path]] = []
    for i, spec in enumerate(specs):
        status = run_status(spec)
        if status.finished or status.starts_done:
            metrics[i] = train_run(spec, bags=bags, data_meta=data_meta, data=data)
        else:
            fresh.append(
                (i, spec, run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise))
            )
    if bags is None and data is None and fresh:
        bags, data_meta = dataset_bags(fresh[0][1].data)
    runs: list[_Run] = []
    members: list[tuple[int, MILRewardModel, TrainConfig]] = []  # (index into runs, model, recipe)
    for _, spec, folder in fresh:
        if data is not None:
            run = _prepare_label_run(spec, folder, data)
        else:
            assert bags is not None
            run = _prepare_run(spec, folder, bags, data_meta or {})
        runs.append(run)
        for j in range(max(spec.train.restarts, 1)):
            seed = spec.train.seed + spec.repeat + j * RESTART_SEED_STRIDE
            torch.manual_seed(seed)
            members.append(
                (len(runs) - 1, build_model(run.model_config), replace(spec.train, seed=seed))
            )
    if members:
        results = train_members(
            [m for _, m, _ in members],
            [runs[r].train for r, _, _ in members],
            [runs[r].val for r, _, _ in members],
            [c for _, _, c in members],
            forms=[runs[r].forms for r, _, _ in members],
            on_epoch=on_epoch,
        )
        for r, run in enumerate(runs):
            kept: _Start | None = None
            starts: list[dict[str, Any]] = []
            for (owner, model, config), result in zip(members, results, strict=True):
                if owner != r:
                    continue
                starts.append(_start_record(model, config.seed, result, run.test))
                if kept is None or result.criterion < kept[2].criterion:
                    kept = (model, config, result)
            assert kept is not None
            saved = _save_run(run, kept, starts, trained_with=len(members))
            metrics[fresh[r][0]] = saved
    return [metrics[i] for i in range(len(specs))]
