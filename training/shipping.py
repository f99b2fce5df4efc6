"""Shipping trained runs: pick each task and architecture's best repeat and publish it.

:func:`collect_runs` gathers the finished runs that ``spectator train`` wrote
(``<runs>/<task>/<arch>/rNN/metrics.json``); :func:`ship_best` publishes, per task and
architecture, the repeat with the best *validation* figure (:func:`selection`; never the
test split) as the next version in a checkpoints folder that ``spectator serve`` reads.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from spectator.models import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint

__all__ = ["MissingRunWeightsError", "collect_runs", "selection", "ship_best", "shipped_versions"]


class MissingRunWeightsError(FileNotFoundError):
    """The repeat to ship has metrics but no weights, and is not the one shipped already."""


def collect_runs(runs: Path) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Every finished run under ``runs`` (``<task>/<arch>/rNN/metrics.json``)."""
    found: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for path in sorted(runs.glob("*/*/r*/metrics.json")):  # label-noise runs live deeper
        metrics = json.loads(path.read_text())
        metrics["_dir"] = str(path.parent)
        found.setdefault((metrics["task"], metrics["arch"]), []).append(metrics)
    return found


def shipped_versions(folder: Path) -> dict[int, Path]:
    """The readable checkpoints in a model's folder, by the version their metadata holds."""
    versions = {}
    for path in folder.glob("v*.safetensors"):
        try:
            versions[int(read_checkpoint(path).metadata["version"])] = path
        except (CheckpointError, KeyError, ValueError):
            continue
    return versions


def selection(runs: list[dict[str, Any]]) -> tuple[str, str]:
    """Which validation figure picks the repeat to ship: ``(metric key, how it reads)``.

    What a shipped model serves is per-step rewards, so the repeat whose per-step rewards
    fit the validation split best (``val_reward_mse``, against the task's oracle rewards,
    which every generated dataset carries) is shipped. Where a repeat lacks that figure (a
    dataset of submitted return labels has no per-step rewards) the return fit decides, as
    the paper's selection does. Training never sees per-step rewards either way. Runs
    trained with preferences or ratings and without validation returns (``val_return_mse``
    null) are chosen by their early-stopping criterion (``val_loss``).
    """
    if runs and all(r.get("val_reward_mse") is not None for r in runs):
        return "val_reward_mse", "lowest validation reward MSE"
    without_returns = any(r.get("val_return_mse") is None for r in runs)
    if runs and without_returns and all(r.get("val_loss") is not None for r in runs):
        return "val_loss", "lowest validation loss (returns, preferences, ratings)"
    return "val_return_mse", "lowest validation return MSE"


def ship_best(
    found: dict[tuple[str, str], list[dict[str, Any]]], dest: Path
) -> list[tuple[str, Path, dict[str, Any]]]:
    """Publishes each (task, arch)'s best-validation repeat (:func:`selection`) as
    ``dest/<task>-<arch>/vN``.

    N is 1 for a new name; when the best run differs from the one shipped (its
    ``shipped_from`` and weights), N is the shipped version + 1 and the older files are
    removed (the repository keeps one version per model; a running server keeps serving
    sessions pinned to versions it already loaded). Metrics go beside it as ``vN.json``.
    The same run with the same weights keeps its version (only ``vN.json`` is rewritten),
    even where the run's metadata changed, e.g. after an extra start that was not kept.
    """
    shipped = []
    for (task, arch), runs in sorted(found.items()):
        metric, selected_by = selection(runs)
        best = min(runs, key=lambda r: r[metric])
        run_file = Path(best["_dir"]) / "model.safetensors"
        stored = read_checkpoint(run_file) if run_file.exists() else None
        folder = dest / f"{task}-{arch}"
        current = shipped_versions(folder)
        record = {k: v for k, v in best.items() if not k.startswith("_")}
        record.update(
            selected_from_repeats=len(runs),
            selected_by=selected_by,
            run=best["_dir"],
        )
        if current:
            latest = read_checkpoint(current[max(current)])
            if latest.metadata.get("shipped_from") == best["_dir"] and (
                stored is None  # the run's weights are gone: what was shipped is what it made
                or latest.metadata.get("weights_hash") == stored.metadata["content_hash"]
                or latest.tensors == stored.tensors
            ):
                # Already shipped. A run whose bookkeeping changed but not its weights (a
                # second start trained and not kept) keeps its version; its sidecar is
                # brought up to date.
                record.update(version=max(current))
                sidecar = current[max(current)].with_suffix(".json")
                sidecar.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
                continue
        if stored is None:
            raise MissingRunWeightsError(
                f"the best {task}-{arch} repeat, {best['_dir']}, has no model.safetensors "
                "(the repository keeps runs' metrics, not their weights): train it again "
                "(experiments/scripts/train_all.sh, or spectator train), then ship"
            )
        version = max(current, default=0) + 1
        source = load_checkpoint(run_file)  # built only for a model that is shipped
        meta = source.metadata
        target = folder / f"v{version}.safetensors"
        save_checkpoint(
            source.model,
            target,
            task=task,
            version=version,
            training=meta.get("training"),
            seed=meta.get("seed"),
            metrics=meta.get("metrics"),
            extra={"shipped_from": best["_dir"], "weights_hash": meta["content_hash"]},
        )
        for old in current.values():
            if old != target:
                old.unlink()
                old.with_suffix(".json").unlink(missing_ok=True)
        record.update(version=version)
        target.with_suffix(".json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
        shipped.append((f"{task}-{arch}", target, record))
    return shipped
