"""Batched MIL training: padded bags, bag-return MSE, Adam, early stopping.

Holds :class:`TrainConfig`, :class:`TrainResult` and :func:`train_model`. The supervision is
at the level of bags (no per-step reward ever reaches the model): each bag's return, and,
given :class:`~spectator.training.label_forms.LabelForms`, pairwise preferences and ordinal
ratings of bags. The return loss is the MSE of predicted against labelled returns in
label-scaled units (Lunar Lander ÷100, Early et al. 2022, appendix E.4), over the bags that
have a return; the other forms add their weighted losses (Bradley–Terry, cumulative-link;
batching, scale and anchoring in :mod:`spectator.training.label_forms`). Early stopping
watches the validation loss (:attr:`EpochLog.val_loss`): the validation return MSE alone
without other forms, else that (where the validation bags have returns) plus the weighted
form losses of the validation labels; it restores the best epoch, the form parameters too.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from spectator.models import MILRewardModel
from spectator.training.adam import FusedAdam, fused_adam_applies
from spectator.training.bags import Bags, length_bucketed_batches
from spectator.training.label_forms import FormTraining, LabelForms
from spectator.training.metrics import evaluate_bags, predict_bags
from spectator.training.relu_init import calibrate_encoder

__all__ = [
    "EpochLog",
    "TrainConfig",
    "TrainResult",
    "huber_delta",
    "return_batches",
    "return_error_loss",
    "train_model",
    "val_return_loss",
]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; recorded in every checkpoint's metadata."""

    lr: float = 1e-3
    batch_size: int = 64
    max_epochs: int = 250
    patience: int = 50
    weight_decay: float = 0.0
    # Cosine decay to lr * min_lr_ratio over max_epochs; 1.0 keeps lr constant.
    min_lr_ratio: float = 1.0
    grad_clip: float | None = 1.0
    # Start every encoder ReLU unit active on this fraction of training steps
    # (spectator.training.relu_init); None keeps torch's default initialisation.
    encoder_active: float | None = None
    # The LSTM's forget-gate bias as training starts (MILRewardModel.set_forget_bias); None
    # keeps the model's own (models.mil_reward_model.FORGET_BIAS, 1.0, at build).
    forget_bias: float | None = None
    # The return loss: None is the squared error; a number h, the Huber loss, quadratic within
    # h × the std of the training returns (label-scaled) and linear beyond, so that a wrong
    # label (the paper's label noise: another episode's return) pulls with a bounded force;
    # the validation criterion is then the same loss on the validation returns.
    return_huber: float | None = None
    # Independent starts per run (spectator.training.runs.train_run): each trains from its own
    # initialisation and the one with the lowest validation return MSE is kept.
    restarts: int = 1
    # Label forms (spectator.training.label_forms): weights of the Bradley–Terry and ordinal
    # losses beside the return MSE (1.0: benchmarks/label_form_weights.py), their
    # temperatures (None: learnt where a kind earlier in returns > preferences > ratings sets
    # the scale, else 1) and the weight of the mean-return anchor of a model without returns
    # (0: off, measured in spectator.training.label_forms).
    preference_weight: float = 1.0
    rating_weight: float = 1.0
    preference_temperature: float | None = None
    rating_temperature: float | None = None
    anchor_weight: float = 0.0
    seed: int = 0
    threads: int = 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class EpochLog:
    epoch: int
    train_loss: float
    val_return_mse: float  # NaN when no validation bag has a return
    seconds: float
    val_loss: float = math.nan  # the early-stopping criterion; NaN: val_return_mse

    @property
    def criterion(self) -> float:
        return self.val_return_mse if math.isnan(self.val_loss) else self.val_loss


@dataclass
class TrainResult:
    best_epoch: int
    best_val_return_mse: float  # at the best epoch (by the criterion); NaN without val returns
    epochs_run: int
    seconds: float
    history: list[EpochLog] = field(default_factory=list)
    #: The best epoch's validation loss (the criterion; inf: none yet).
    best_val_loss: float = math.inf
    #: The form losses' learnt parameters and weights at the best epoch, when trained on forms.
    label_forms: dict[str, Any] | None = None

    @property
    def criterion(self) -> float:
        """What chooses between starts: the best validation loss."""
        return self.best_val_loss if math.isfinite(self.best_val_loss) else self.best_val_return_mse


def _lr_at(config: TrainConfig, epoch: int) -> float:
    if config.min_lr_ratio >= 1.0:
        return config.lr
    progress = min(epoch / max(config.max_epochs - 1, 1), 1.0)
    ratio = config.min_lr_ratio + (1 - config.min_lr_ratio) * 0.5 * (
        1 + math.cos(math.pi * progress)
    )
    return config.lr * ratio


def return_batches(train: Bags, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One epoch's return batches: length-bucketed over the bags that have a return (all of
    them, as before label forms, when every bag has one)."""
    if train.has_return is None:
        return list(length_bucketed_batches(train.lengths, batch_size, rng))
    have = train.return_index()
    if not len(have):
        return []
    return [have[b] for b in length_bucketed_batches(train.lengths[have], batch_size, rng)]


def huber_delta(config: TrainConfig, train: Bags, scale: float) -> float | None:
    """The Huber loss's threshold for ``train``'s labelled returns (label-scaled), or ``None``
    for the squared error (``config.return_huber`` unset)."""
    if config.return_huber is None:
        return None
    if config.return_huber <= 0:
        raise ValueError(f"return_huber must be positive, not {config.return_huber}")
    have = train.returns if train.has_return is None else train.returns[train.has_return]
    std = float(np.std(np.asarray(have, np.float64) / scale)) if len(have) else 0.0
    return config.return_huber * max(std, 1e-6)


def return_error_loss(err: torch.Tensor, delta: float | torch.Tensor | None) -> torch.Tensor:
    """Each label-scaled return error's loss: ``err²``, or with ``delta`` (a number, or a tensor
    that broadcasts against ``err``: each member's own) the Huber loss scaled to match it
    inside (``err²`` within ``delta``, ``2·delta·|err| − delta²`` beyond)."""
    if delta is None:
        return err**2
    size = err.abs()
    return torch.where(size <= delta, err**2, 2.0 * delta * size - delta * delta)


def val_return_loss(model: MILRewardModel, val: Bags, delta: float | None) -> tuple[float, float]:
    """The validation return MSE and the return part of the early-stopping criterion (the
    MSE itself, or with ``delta`` the mean Huber loss), both NaN without labelled returns."""
    if delta is None:
        mse = evaluate_bags(model, val).return_mse
        return mse, mse
    pred, _ = predict_bags(model, val)
    have = np.ones(len(val), bool) if val.has_return is None else val.has_return
    if not have.any():
        return math.nan, math.nan
    err = torch.from_numpy(
        ((pred[have] - val.returns[have]) / model.config.label_scale).astype(np.float64)
    )
    return float((err**2).mean()), float(return_error_loss(err, delta).mean())


def train_model(
    model: MILRewardModel,
    train: Bags,
    val: Bags,
    config: TrainConfig,
    *,
    forms: LabelForms | None = None,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
) -> TrainResult:
    """Trains ``model`` in place and leaves it holding the best validation epoch's weights.

    ``model`` must already carry the training split's normaliser and the task's label scale.
    ``forms`` holds preferences and ratings over ``train``'s and ``val``'s bags (module
    docstring); their learnt parameters end in ``TrainResult.label_forms``.

    Raises:
        ValueError: no label at all in ``train`` or none in ``val`` (with ``forms``).
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    if config.forget_bias is not None:
        model.set_forget_bias(config.forget_bias)
    if config.encoder_active is not None:
        sample = train.valid_steps()
        pick = rng.choice(len(sample), size=min(len(sample), 50_000), replace=False)
        calibrate_encoder(model, torch.from_numpy(sample[np.sort(pick)]), config.encoder_active)
    scale = model.config.label_scale
    plan = FormTraining.make(config, train, forms, float(scale))
    _check_labels(train, val, forms, plan)
    delta = huber_delta(config, train, float(scale))
    groups: list[dict[str, Any]] = [{"params": list(model.parameters())}]
    if plan is not None:
        groups.append({"params": list(plan.head.parameters()), "weight_decay": 0.0})
    # Fused: one kernel over every parameter (0.16 ms a step for a nav2d CSC model against
    # 0.7 ms for torch's default one tensor at a time, measured on one CPU thread), called
    # without torch.optim, whose first optimiser imports torch._dynamo (2.2 s; adam.py).
    optimiser: FusedAdam | torch.optim.Adam
    if fused_adam_applies(p for group in groups for p in group["params"]):
        optimiser = FusedAdam(groups, lr=config.lr, weight_decay=config.weight_decay)
    else:
        optimiser = torch.optim.Adam(groups, lr=config.lr, weight_decay=config.weight_decay)
    clipped = [p for group in groups for p in group["params"]]
    result = TrainResult(best_epoch=-1, best_val_return_mse=math.inf, epochs_run=0, seconds=0.0)
    best_state = copy.deepcopy(model.state_dict())
    best_head = None if plan is None else copy.deepcopy(plan.head.state_dict())
    start = time.perf_counter()
    for epoch in range(config.max_epochs):
        t0 = time.perf_counter()
        for group in optimiser.param_groups:
            group["lr"] = _lr_at(config, epoch)
        model.train()
        total, count = 0.0, 0
        batches = return_batches(train, config.batch_size, rng)
        steps = None if plan is None else plan.steps(len(batches), config.batch_size)
        for i in range(len(batches) if steps is None else len(steps)):
            loss: torch.Tensor | None = None
            n = 0
            if i < len(batches):
                x, lengths, y = train.batch(batches[i])
                out = model(x, lengths)
                loss = torch.mean(return_error_loss((out.returns - y) / scale, delta))
                n += len(batches[i])
            if steps is not None and plan is not None and len(steps[i]):
                x, lengths, _ = train.batch(steps[i].bags)
                form_loss = plan.step_loss(model(x, lengths).returns / scale, steps[i])
                assert form_loss is not None
                loss = form_loss if loss is None else loss + form_loss
                n += len(steps[i])
            assert loss is not None  # every step has a label (label_forms)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            if plan is not None:
                plan.zero_missing_grads()
            if config.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(clipped, config.grad_clip)
            optimiser.step()
            total += float(loss.detach()) * n
            count += n
        val_mse, val_return = val_return_loss(model, val, delta)
        val_loss = val_return if plan is None else plan.val_loss(model, val, val_return)
        log = EpochLog(
            epoch, total / max(count, 1), val_mse, time.perf_counter() - t0,
            math.nan if plan is None and delta is None else val_loss,
        )  # fmt: skip
        result.history.append(log)
        result.epochs_run = epoch + 1
        if val_loss < result.best_val_loss:
            result.best_val_loss = val_loss
            result.best_val_return_mse = val_mse
            result.best_epoch = epoch
            best_state = copy.deepcopy(model.state_dict())
            if plan is not None:
                best_head = copy.deepcopy(plan.head.state_dict())
        if on_epoch is not None:
            on_epoch(log, result)
        if not math.isfinite(log.train_loss) or epoch - result.best_epoch >= config.patience:
            break
    model.load_state_dict(best_state)
    model.eval()
    if plan is not None and best_head is not None:
        plan.head.load_state_dict(best_head)
        result.label_forms = plan.state(model, train)
    result.seconds = time.perf_counter() - start
    return result


def _check_labels(
    train: Bags, val: Bags, forms: LabelForms | None, plan: FormTraining | None
) -> None:
    """Raises ValueError when ``train`` has no label or (with forms) ``val`` has none."""
    if plan is None:
        if not train.all_returns and not len(train.return_index()):
            raise ValueError("the training bags have no label: no return, preference or rating")
        return
    assert forms is not None
    forms.val.check(len(val), forms.levels, "validation labels")
    kinds = (plan.head.uses_preferences and len(forms.val.preferences)) or (
        plan.head.uses_ratings and len(forms.val.ratings)
    )
    if not kinds and not len(val.return_index()):
        raise ValueError(
            "the validation split has no label of a kind trained on, so early stopping has "
            "nothing to watch"
        )
