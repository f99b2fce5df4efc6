"""Ensembles from trained runs: :func:`ensemble_from_runs` and :func:`ship_ensemble`.

The members are runs of one task and architecture (``spectator train`` writes them to
``<runs>/<task>/<arch>/rNN/``): the paper's repeats, each trained on its own split with its
own normaliser, which each member keeps. :func:`ship_ensemble` publishes them as the next
version of the ensemble's served name, ``<task>-ens-<arch>`` (beside the ``<task>-<arch>``
single models, in the folder ``spectator serve`` reads), with every member's run, weights
hash and metrics in the metadata.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spectator.models import (
    ENSEMBLE_VARIANT,
    Checkpoint,
    EnsembleRewardModel,
    MILRewardModel,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
    served_name,
)
from spectator.training.bags import Bags
from spectator.training.metrics import predict_bags
from spectator.training.shipping import shipped_versions

__all__ = [
    "ShippedEnsemble",
    "agreement_episodes",
    "best_by_validation",
    "ensemble_from_runs",
    "member_agreement",
    "most_agreeing",
    "most_agreeing_runs",
    "repeat_folders",
    "shared_split_metrics",
    "ship_ensemble",
]

#: What each member's record keeps of its run's ``metrics.json``.
_MEMBER_FIELDS = (
    "repeat",
    "seed",
    "split_seed",
    "label_noise",
    "best_epoch",
    "val_return_mse",
    "val_reward_mse",
    "test_return_mse",
    "test_reward_mse",
)


@dataclass(frozen=True)
class ShippedEnsemble:
    """What :func:`ship_ensemble` did: the served name, the version and file, its metadata,
    and whether it was new (False: the latest version already held these members)."""

    name: str
    version: int
    path: Path
    metadata: dict[str, Any]
    written: bool


def repeat_folders(runs: Path, repeats: Sequence[int] | None = None) -> list[Path]:
    """``runs/rNN`` for each repeat (``runs`` is ``<runs>/<task>/<arch>``), or, without
    ``repeats``, every repeat there with weights, in order."""
    if repeats is not None:
        return [runs / f"r{int(k):02d}" for k in repeats]
    return sorted(p.parent for p in runs.glob("r[0-9]*/model.safetensors"))


def best_by_validation(folders: Sequence[Path], n: int) -> list[Path]:
    """The ``n`` runs of ``folders`` with the lowest validation return MSE (each run's
    ``metrics.json``), in their given order."""
    if n > len(folders):
        raise ValueError(f"asked for the best {n} of {len(folders)} runs")
    scores = []
    for folder in folders:
        metrics_file = folder / "metrics.json"
        value = (
            json.loads(metrics_file.read_text()).get("val_return_mse")
            if metrics_file.exists()
            else None
        )
        if not isinstance(value, (int, float)):
            raise ValueError(f"{folder} records no validation return MSE to choose by")
        scores.append(float(value))
    keep = set(sorted(range(len(folders)), key=lambda i: scores[i])[:n])
    return [f for i, f in enumerate(folders) if i in keep]


def member_agreement(models: Sequence[MILRewardModel], bags: Bags) -> NDArray[np.float64]:
    """The (M, M) matrix of the members' agreement on ``bags``: the linear correlation of
    member i's per-step rewards with member j's over every step of every bag. No labels are
    needed (stored, unlabelled episodes will do), and it is blind to each member's offset and
    scale, which preference-trained members fix only up to an increasing map."""
    if len(models) < 2:
        raise ValueError("agreement needs at least two members")
    mask = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
    rewards = np.stack([predict_bags(m, bags)[1][mask] for m in models]).astype(np.float64)
    if rewards.shape[1] < 2 or np.any(rewards.std(axis=1) == 0):
        raise ValueError("a member's rewards are constant on these bags: no agreement to read")
    return np.asarray(np.corrcoef(rewards), np.float64)


def most_agreeing(agreement: NDArray[np.float64], n: int) -> list[int]:
    """The ``n`` members that agree most among themselves, ascending: the most agreeing pair,
    then, one at a time, the member whose mean agreement with those chosen is highest (ties to
    the lower index). ``n = 1`` is the member with the highest mean agreement with the others.

    Members that train into a worse basin (a hidden state that tracks the history less well)
    disagree with the rest each in its own way, while good members agree with each other
    because they agree with the truth; the validation loss does not always tell them apart
    (docs/guide/label-efficiency.md, *Members picked by agreement*)."""
    m = agreement.shape[0]
    if agreement.shape != (m, m):
        raise ValueError(f"agreement must be a square matrix, got shape {agreement.shape}")
    if not 1 <= n <= m:
        raise ValueError(f"asked for {n} of {m} members")
    if n == m:
        return list(range(m))
    off = agreement - np.diag(np.diag(agreement))
    if n == 1:
        return [int(np.argmax(off.sum(axis=1)))]
    upper = np.triu(np.ones((m, m), bool), k=1)
    pairs = np.argwhere(upper)
    i, j = pairs[int(np.argmax(agreement[upper]))]
    chosen = [int(i), int(j)]
    while len(chosen) < n:
        rest = [k for k in range(m) if k not in chosen]
        means = [float(np.mean(agreement[k, chosen])) for k in rest]
        chosen.append(rest[int(np.argmax(means))])
    return sorted(chosen)


def _load_runs(folders: Sequence[Path]) -> list[Checkpoint]:
    if not folders:
        raise ValueError("an ensemble needs at least one run")
    if len(set(folders)) != len(folders):
        raise ValueError("a run is named twice: each member is a different run")
    checkpoints = []
    for folder in folders:
        path = folder / "model.safetensors"
        if not path.exists():
            raise FileNotFoundError(
                f"{folder} has no model.safetensors (the repository keeps runs' metrics, not "
                "their weights): train it (spectator train), then build the ensemble"
            )
        checkpoints.append(load_checkpoint(path))
    tasks = {c.metadata["task"] for c in checkpoints}
    if len(tasks) > 1:
        raise ValueError(f"the runs are of different tasks ({', '.join(sorted(tasks))})")
    for c in checkpoints:
        if isinstance(c.model, EnsembleRewardModel):
            raise ValueError(f"{c.path} is an ensemble already: name the runs it was made of")
    return checkpoints


def ensemble_from_runs(folders: Sequence[Path]) -> EnsembleRewardModel:
    """The runs' models (each folder's ``model.safetensors``) as one ensemble, in order.

    Raises:
        FileNotFoundError: a run has no weights.
        ValueError: the runs differ in task, architecture or size (their normalisers may
            differ: each member applies its own).
    """
    return EnsembleRewardModel([c.model for c in _load_runs(folders)]).eval()


def most_agreeing_runs(
    folders: Sequence[Path], bags: Bags, n: int, task: str | None = None
) -> list[Path]:
    """The ``n`` runs of ``folders`` whose models agree most among themselves on ``bags``
    (:func:`member_agreement`, :func:`most_agreeing`), in their given order: the choice for
    runs that record no validation return MSE (preferences or ratings only), or whose
    validation figure does not tell a member that trained into a worse basin apart.
    ``task``, where known, is the bags' task, checked against the runs'."""
    if n > len(folders):
        raise ValueError(f"asked for the {n} most agreeing of {len(folders)} runs")
    checkpoints = _load_runs(folders)
    runs_task = checkpoints[0].metadata["task"]
    if task is not None and task != runs_task:
        raise ValueError(f"the episodes are of task {task!r}, the runs of {runs_task!r}")
    models = [c.model for c in checkpoints]
    dims = {m.config.obs_dim for m in models}
    if dims != {bags.observations.shape[2]}:
        raise ValueError(
            f"the episodes have {bags.observations.shape[2]} features a step, the runs' models "
            f"take {', '.join(map(str, sorted(dims)))}: episodes of another task?"
        )
    keep = set(most_agreeing(member_agreement(models, bags), n))
    return [f for i, f in enumerate(folders) if i in keep]


def _joined(parts: Sequence[Bags]) -> Bags:
    """The bags of ``parts`` as one set, padded to the longest (their rewards dropped)."""
    parts = [b for b in parts if len(b)]
    if not parts:
        raise ValueError("no episodes to read the agreement on")
    t = max(b.observations.shape[1] for b in parts)
    d = parts[0].observations.shape[2]
    obs = np.zeros((sum(len(b) for b in parts), t, d), np.float32)
    at = 0
    for b in parts:
        obs[at : at + len(b), : b.observations.shape[1]] = b.observations
        at += len(b)
    lengths = np.concatenate([b.lengths for b in parts]).astype(np.int64)
    return Bags(obs, lengths, np.zeros(len(lengths), np.float32))


def agreement_episodes(source: str, task: str) -> Bags:
    """Episodes of ``task`` to read members' agreement on: a dataset file (``spectator data
    generate``'s ``.npz``, whose task must be ``task``), or a label store's URL (anything with
    ``://``), whose episodes of ``task`` that carry a label of any kind are read (the labels
    themselves are not used).

    Raises:
        ValueError: a missing or unreadable file, episodes of another task, or none.
        LabelTrainingError: the store cannot be read or holds no labels of ``task``.
    """
    if "://" in source:
        from spectator.training.label_runs import load_label_data

        data = load_label_data(source, task)
        return _joined([data.train, data.val, data.test])
    from spectator.training.runs import dataset_bags

    bags, meta = dataset_bags(Path(source))
    found = meta.get("task")
    if found is not None and found != task:
        raise ValueError(f"{source} holds episodes of task {found!r}, the runs are of {task!r}")
    return bags


def _member_record(folder: Path, checkpoint: Checkpoint) -> dict[str, Any]:
    metrics_file = folder / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.exists() else {}
    metrics = {**checkpoint.metadata.get("metrics", {}), **metrics}
    record: dict[str, Any] = {
        "run": str(folder),
        "weights_hash": checkpoint.metadata["content_hash"],
    }
    record.update({k: metrics[k] for k in _MEMBER_FIELDS if k in metrics})
    if record.get("seed") is None:
        record["seed"] = checkpoint.metadata.get("seed")
    return record


def shared_split_metrics(
    ensemble: EnsembleRewardModel, checkpoints: Sequence[Checkpoint]
) -> dict[str, float]:
    """The ensemble's own ``val_`` and ``test_`` return and reward MSE (its mean's, as
    served), where every member was trained on one split (the same ``split_seed``, dataset
    file and no label noise) of a dataset file that is still there; else nothing."""
    from spectator.training.datasets import split_indices
    from spectator.training.metrics import evaluate_bags
    from spectator.training.runs import dataset_bags

    trainings = [c.metadata.get("training", {}) for c in checkpoints]
    keys = {(t.get("dataset"), t.get("split_seed"), t.get("label_noise") or 0.0) for t in trainings}
    if len(keys) != 1:
        return {}
    [(dataset, split, noise)] = keys
    if not isinstance(dataset, str) or not isinstance(split, int) or noise:
        return {}
    path = Path(dataset)
    if not path.is_file():
        return {}
    bags, _ = dataset_bags(path)
    _, val_idx, test_idx = split_indices(len(bags), seed=split)
    out: dict[str, float] = {}
    for part, idx in (("val", val_idx), ("test", test_idx)):
        figures = evaluate_bags(ensemble, bags.subset(idx))
        out[f"{part}_return_mse"] = figures.return_mse
        if figures.reward_mse is not None:
            out[f"{part}_reward_mse"] = figures.reward_mse
    return out


def ship_ensemble(
    folders: Sequence[Path], dest: Path, *, variant: str = ENSEMBLE_VARIANT
) -> ShippedEnsemble:
    """Writes the runs' ensemble as the next version of ``<task>-<variant>-<arch>`` in
    ``dest`` (``dest/<name>/vN.safetensors``, its record beside it as ``vN.json``).

    N is one more than the highest version there (1 for a new name); older versions stay, so
    sessions pinned to them keep stepping. When the latest version already holds these
    members (the same runs' weights, in order) nothing is written.

    The metadata records each member's run, weights hash and metrics (``member_metrics``),
    the members' training recipes, and, as ``metrics``, the mean over members of each of
    their own figures (``members_mean_<figure>``; where each member's test split is its own,
    this is not the ensemble's test figure) and, where the members share one split of one
    dataset that is still there (``spectator train --split-seed``), the ensemble's own
    figures on it (:func:`shared_split_metrics`).
    """
    checkpoints = _load_runs(folders)
    ensemble = EnsembleRewardModel([c.model for c in checkpoints])
    task = checkpoints[0].metadata["task"]
    records = [_member_record(f, c) for f, c in zip(folders, checkpoints, strict=True)]
    weights = [r["weights_hash"] for r in records]
    name = served_name({"task": task, "variant": variant, "model": {"arch": ensemble.arch}})
    folder = dest / name
    current = shipped_versions(folder)
    if current:
        latest = read_checkpoint(current[max(current)]).metadata
        if [m.get("weights_hash") for m in latest.get("member_metrics", [])] == weights:
            return ShippedEnsemble(name, max(current), current[max(current)], latest, False)
    figures = sorted({k for r in records for k in r if k.endswith("_mse")})
    metrics = {
        f"members_mean_{k}": statistics.fmean(r[k] for r in records)
        for k in figures
        if all(isinstance(r.get(k), (int, float)) for r in records)
    }
    metrics.update(shared_split_metrics(ensemble, checkpoints))
    version = max(current, default=0) + 1
    target = folder / f"v{version}.safetensors"
    metadata = save_checkpoint(
        ensemble,
        target,
        task=task,
        version=version,
        variant=variant,
        training={"members": [c.metadata.get("training", {}) for c in checkpoints]},
        seed=None,
        metrics=metrics,
        extra={"member_metrics": records},
    )
    record = {
        "name": name,
        "version": version,
        "members": len(records),
        "metrics": metrics,
        "member_metrics": records,
    }
    target.with_suffix(".json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return ShippedEnsemble(name, version, target, metadata, True)
