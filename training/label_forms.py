"""Label forms beyond returns: pairwise preferences and ordinal ratings of bags, their losses.

Holds the labels (:class:`Preferences`, :class:`Ratings`, one split's :class:`FormLabels`, a
run's :class:`LabelForms`), the losses (:func:`bradley_terry_loss`, :func:`ordinal_loss`,
with :func:`ordered_thresholds` and :func:`ordinal_probabilities`), the trained parameters of
those losses (:class:`FormHead`), what a training loop needs of them (:class:`FormTraining`:
the per-step batches, the step loss, the validation loss) and their evaluation
(:func:`evaluate_forms`, :func:`pair_accuracy`).

**Labels.** A preference is a pair of bags (indices ``a``, ``b`` into one :class:`Bags`) and an
outcome: 1 when ``a`` ≻ ``b``, 0 when ``b`` ≻ ``a``, ½ for a tie. A rating is a bag and a
level on an ordered scale of K levels (0 = worst; the store's default is bad / neutral /
good). A bag may carry any mix of a return, ratings and preferences.

**Losses** (all on the bags' predicted returns R̂ in *label-scaled* units, R̂ ÷ the task's
label scale, as the return MSE):

- *Bradley–Terry*: P(a ≻ b) = σ((R̂_a − R̂_b) / τ); the loss is the cross-entropy against the
  outcome, a tie a ½ target (its loss is least, log 2, at R̂_a = R̂_b). τ is a given
  temperature or a learnt one, parametrised as log τ.
- *Ordinal, cumulative-link (logistic)*: P(y ≤ k) = σ((θ_k − R̂) / s) for the K − 1 ordered
  thresholds θ_1 < … < θ_{K−1}, so P(y = k) = σ((θ_{k+1} − R̂)/s) − σ((θ_k − R̂)/s) (θ_0 = −∞,
  θ_K = +∞); the loss is −log P(y). The thresholds are learnt, parametrised as θ_1 and
  softplus increments (θ_{k+1} = θ_k + softplus(u_k)), so they stay ordered; s is given or
  learnt (log s). The difference of sigmoids is computed as σ(a)·σ(−b)·(1 − e^{−(a−b)}),
  in logs, so no probability underflows to log 0.

A step's loss is ``return MSE + preference_weight · BT + rating_weight · ordinal`` (+ the
anchor below), each term the mean over that kind's labels in the step, present only when the
step has labels of that kind (:class:`~spectator.training.mil_training.TrainConfig` holds the
weights). Their defaults, 1.0 each, come from a small measurement on a toy counting task
(``python -m benchmarks.label_form_weights``: 30 returns with 300 noiseless pairs, or with 200
ratings; 1.0 was the best of 0.3 / 1 / 3 for preferences and as good as either for ratings):
a starting point, not a tuned value.

**Scale and anchoring: what a model trained on these forms serves.** Preferences fix returns
only up to an increasing map, and Bradley–Terry narrows that to an affine one: BT is
invariant to adding a constant to every return, and to scaling the returns and τ together.
Ratings are likewise invariant to shifting the returns with the thresholds, and to scaling
them with s. So the scale is set by the first kind present in the training split, in this
order:

1. *return labels*: the model serves returns in the labels' units; τ and s (unless given)
   are learnt, and mean the labellers' noise in return units;
2. else *preferences*: τ = 1 (unless given), so R̂_a − R̂_b is the log-odds that a is
   preferred to b (label-scaled); s (unless given) is learnt;
3. else *ratings*: s = 1 (unless given): R̂ is the cumulative-logit scale of the ratings.

Without return labels the *shift* is left free in training and anchored in the record: the
checkpoint's ``training.label_forms.train_return_mean`` is the mean predicted return over the
training bags (label-scaled), so ``R̂ − train_return_mean`` is the centred return (mean 0 over
the training bags) in log-odds units. The served model is not shifted: its output is what it
learnt. A penalty that pulls the mean to 0 in training is there (``anchor_weight`` · m², m the
mean predicted return over the training bags, its gradient estimated at each step as
``2 · anchor_weight · m̂ · ∂(mean R̂ over the step's bags)`` with m̂ a running mean of the
steps' means, :data:`ANCHOR_RATE`) but off by default (0), measured: on the counting task of
the tests (150 bags, 300 noiseless pairs, CSC toy, 30 epochs) it did centre the returns (mean
10.0 unanchored, 2.4 at weight 0.1) but shrank their spread (standard deviation 7.4 → 2.3)
and worsened the fit (validation BT loss 0.21 → 0.32; a plain (batch mean)² penalty at 0.01:
4.2 and 0.28): for a model that cannot shift every return alike, whatever its length (a
per-step shift c moves a bag's return by c·T), lowering the mean competes with the ranking.

The learnt τ, s and thresholds are training parameters, saved in the checkpoint's metadata
(``training.label_forms``), not in the model: a served model's reward is its output, whatever
labels it learnt from. Evaluate such a model with scale-free figures
(:func:`spectator.training.metrics.evaluate_fit`: per-step rank and linear correlation, MSE
after the best affine map) and with pairwise accuracy.

**Batching** (:meth:`FormTraining.steps`). An epoch is S = max(return batches, ⌈pairs / B⌉,
⌈ratings / B⌉) optimiser steps, B the batch size. Step i takes return batch i (the usual
length-bucketed batches, over the bags with a return, as before; none once they are over)
and the i-th of S near-equal parts of this epoch's shuffled pairs and of its shuffled ratings,
so every label is used once an epoch and every step has at least one label. The bags the
step's pairs and ratings refer to are forwarded together, once each. The shuffles draw from a
generator of their own (``default_rng([seed, 21])``), so return batches are those of training
without other forms. The form parameters get a gradient (zero when the step holds none of
their labels) at every step, so Adam's step counts agree across all parameters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from spectator.training.bags import Bags

if TYPE_CHECKING:
    from spectator.models import MILRewardModel


class FormConfig(Protocol):
    """What the form losses read of a recipe (:class:`~spectator.training.mil_training.
    TrainConfig` has all of it; a Protocol, so that this module needs no import of that one,
    which imports this)."""

    @property
    def seed(self) -> int: ...
    @property
    def preference_weight(self) -> float: ...
    @property
    def rating_weight(self) -> float: ...
    @property
    def anchor_weight(self) -> float: ...
    @property
    def preference_temperature(self) -> float | None: ...
    @property
    def rating_temperature(self) -> float | None: ...


__all__ = [
    "ANCHOR_RATE",
    "DEFAULT_LEVELS",
    "FORM_SEED",
    "OUTCOME_TARGETS",
    "FormHead",
    "FormLabels",
    "FormStep",
    "FormTraining",
    "LabelForms",
    "Preferences",
    "Ratings",
    "bradley_terry_loss",
    "evaluate_forms",
    "noiseless_preferences",
    "ordered_thresholds",
    "ordinal_log_likelihood",
    "ordinal_loss",
    "ordinal_probabilities",
    "pair_accuracy",
]

#: The target P(a ≻ b) of each outcome a store records.
OUTCOME_TARGETS: dict[str, float] = {"a": 1.0, "b": 0.0, "tie": 0.5}
#: Levels of the store's default scale (bad, neutral, good).
DEFAULT_LEVELS = 3
#: The form shuffles' generator is ``default_rng([seed, FORM_SEED])``.
FORM_SEED = 21
#: How fast the anchor's running mean of the predicted returns follows the steps' means.
ANCHOR_RATE = 0.1

_I64 = np.int64


def _ints(x: Any) -> NDArray[np.int64]:
    return np.asarray(x, dtype=_I64).reshape(-1)


@dataclass(frozen=True)
class Preferences:
    """Pairs of bags ``a[i]``, ``b[i]`` and each pair's ``outcome`` (1: a ≻ b, 0: b ≻ a, ½)."""

    a: NDArray[np.int64]
    b: NDArray[np.int64]
    outcome: NDArray[np.float32]

    def __post_init__(self) -> None:
        if not (self.a.shape == self.b.shape == self.outcome.shape) or self.a.ndim != 1:
            raise ValueError("a, b and outcome need one entry per pair")
        if len(self.a) and np.any(self.a == self.b):
            raise ValueError("a preference compares two different bags")
        if not np.isin(self.outcome, (0.0, 0.5, 1.0)).all():
            raise ValueError("outcomes are 1 (a preferred), 0 (b preferred) or 0.5 (a tie)")

    @classmethod
    def of(cls, a: Any, b: Any, outcome: Any) -> Preferences:
        return cls(_ints(a), _ints(b), np.asarray(outcome, np.float32).reshape(-1))

    @classmethod
    def empty(cls) -> Preferences:
        return cls.of([], [], [])

    def __len__(self) -> int:
        return len(self.a)

    def subset(self, index: NDArray[np.int64]) -> Preferences:
        return Preferences(self.a[index], self.b[index], self.outcome[index])

    def bags(self) -> NDArray[np.int64]:
        """The bags the pairs refer to, sorted, once each."""
        return np.unique(np.concatenate([self.a, self.b]))


@dataclass(frozen=True)
class Ratings:
    """Ratings ``level[i]`` (0 = worst) of bags ``bag[i]``."""

    bag: NDArray[np.int64]
    level: NDArray[np.int64]

    def __post_init__(self) -> None:
        if self.bag.shape != self.level.shape or self.bag.ndim != 1:
            raise ValueError("bag and level need one entry per rating")
        if len(self.level) and self.level.min() < 0:
            raise ValueError("rating levels count from 0 (the worst)")

    @classmethod
    def of(cls, bag: Any, level: Any) -> Ratings:
        return cls(_ints(bag), _ints(level))

    @classmethod
    def empty(cls) -> Ratings:
        return cls.of([], [])

    def __len__(self) -> int:
        return len(self.bag)

    def subset(self, index: NDArray[np.int64]) -> Ratings:
        return Ratings(self.bag[index], self.level[index])


@dataclass(frozen=True)
class FormLabels:
    """One split's preferences and ratings, over that split's :class:`Bags`."""

    preferences: Preferences = field(default_factory=Preferences.empty)
    ratings: Ratings = field(default_factory=Ratings.empty)

    def __len__(self) -> int:
        return len(self.preferences) + len(self.ratings)

    def bags(self) -> NDArray[np.int64]:
        """Every bag a label refers to, sorted, once each."""
        return np.unique(np.concatenate([self.preferences.bags(), self.ratings.bag]))

    def check(self, bags: int, levels: int, what: str = "labels") -> None:
        """Raises ValueError unless every index is a bag of ``bags`` and every level < K."""
        index = np.concatenate([self.preferences.a, self.preferences.b, self.ratings.bag])
        if len(index) and (index.min() < 0 or index.max() >= bags):
            raise ValueError(f"{what} refer to bag {int(index.max())} of {bags}")
        if len(self.ratings) and self.ratings.level.max() >= levels:
            raise ValueError(f"{what}: rating level {int(self.ratings.level.max())} of {levels}")

    def local(
        self, pairs: NDArray[np.int64], ratings: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], Preferences, Ratings]:
        """The bags of ``pairs`` and ``ratings`` (indices of this split's labels) and those
        labels re-indexed into that bag list."""
        p, r = self.preferences.subset(pairs), self.ratings.subset(ratings)
        bags = np.unique(np.concatenate([p.a, p.b, r.bag]))
        return (
            bags,
            Preferences(np.searchsorted(bags, p.a), np.searchsorted(bags, p.b), p.outcome),
            Ratings(np.searchsorted(bags, r.bag), r.level),
        )


@dataclass(frozen=True)
class LabelForms:
    """A run's preferences and ratings by split, each over that split's bags, and the
    rating scale's number of levels K."""

    train: FormLabels = field(default_factory=FormLabels)
    val: FormLabels = field(default_factory=FormLabels)
    test: FormLabels = field(default_factory=FormLabels)
    levels: int = DEFAULT_LEVELS

    def __post_init__(self) -> None:
        if self.levels < 2:
            raise ValueError(f"a rating scale needs at least 2 levels, got {self.levels}")

    def counts(self) -> dict[str, dict[str, int]]:
        """``{"preference": {split: n}, "rating": {split: n}}``."""
        parts = {"train": self.train, "val": self.val, "test": self.test}
        return {
            "preference": {name: len(p.preferences) for name, p in parts.items()},
            "rating": {name: len(p.ratings) for name, p in parts.items()},
        }


def noiseless_preferences(returns: NDArray[Any], n: int, rng: np.random.Generator) -> Preferences:
    """A noiseless labeller's preferences: ``n`` pairs of bags drawn uniformly (a pair of a bag
    with itself is dropped, so slightly fewer come back), each labelled by the bags' true
    ``returns``: 1 when a's is higher, 0 when b's is, a tie (½) when they are equal."""
    a, b = rng.integers(0, len(returns), n), rng.integers(0, len(returns), n)
    a, b = a[a != b], b[a != b]
    ra, rb = returns[a], returns[b]
    return Preferences.of(a, b, np.where(ra > rb, 1.0, np.where(ra < rb, 0.0, 0.5)))


# -- the losses ---------------------------------------------------------------------------


def bradley_terry_loss(
    returns_a: Tensor, returns_b: Tensor, outcome: Tensor, log_temperature: Tensor
) -> Tensor:
    """Mean cross-entropy of P(a ≻ b) = σ((R_a − R_b)/τ), τ = exp(``log_temperature``),
    against ``outcome`` (1, 0 or ½)."""
    logits = (returns_a - returns_b) / torch.exp(log_temperature)
    return F.binary_cross_entropy_with_logits(logits, outcome)


def ordered_thresholds(first: Tensor, increments: Tensor) -> Tensor:
    """θ (K − 1,): θ_1 = ``first``, θ_{k+1} = θ_k + softplus(``increments[k]``)."""
    return torch.cat([first.reshape(1), first + torch.cumsum(F.softplus(increments), 0)])


def ordinal_log_likelihood(
    returns: Tensor, level: Tensor, thresholds: Tensor, log_scale: Tensor
) -> Tensor:
    """log P(y = ``level``) (N,) of the cumulative-logit model (module docstring)."""
    top = len(thresholds)  # K - 1: the highest level
    upper = level.clamp(max=top - 1)
    lower = (level - 1).clamp(min=0)
    inv = torch.exp(-log_scale)
    a = (thresholds[upper] - returns) * inv  # the level's upper threshold
    b = (thresholds[lower] - returns) * inv  # its lower one
    has_upper, has_lower = level < top, level > 0
    middle = has_upper & has_lower
    zero = torch.zeros_like(a)
    out = torch.where(has_upper, F.logsigmoid(a), zero)
    out = out + torch.where(has_lower, F.logsigmoid(-b), zero)
    # a - b = (θ_upper - θ_lower)/s does not depend on R; 1 elsewhere, so no log 0 anywhere.
    gap = torch.where(middle, (thresholds[upper] - thresholds[lower]) * inv, torch.ones_like(a))
    return out + torch.where(middle, torch.log(-torch.expm1(-gap.clamp(min=1e-12))), zero)


def ordinal_loss(returns: Tensor, level: Tensor, thresholds: Tensor, log_scale: Tensor) -> Tensor:
    """Mean −log P(y = ``level``) over the ratings."""
    return -ordinal_log_likelihood(returns, level, thresholds, log_scale).mean()


def ordinal_probabilities(returns: Tensor, thresholds: Tensor, log_scale: Tensor) -> Tensor:
    """P(y = k) (N, K) for every level k."""
    levels = len(thresholds) + 1
    columns = [
        ordinal_log_likelihood(
            returns, torch.full_like(returns, k, dtype=torch.long), thresholds, log_scale
        )
        for k in range(levels)
    ]
    return torch.stack(columns, 1).exp()


def _softplus_inverse(y: float) -> float:
    return y + math.log(-math.expm1(-y))


class FormHead(nn.Module):
    """The trained parameters of the form losses (not part of the reward model).

    ``log_temperature`` (BT, when preferences are used), ``threshold_first``,
    ``threshold_increments`` and ``log_rating_scale`` (when ratings are); each temperature is a
    parameter when learnt, else a buffer holding the given value.
    """

    def __init__(
        self,
        *,
        levels: int = DEFAULT_LEVELS,
        preferences: bool = True,
        ratings: bool = True,
        temperature: float = 1.0,
        learn_temperature: bool = True,
        rating_scale: float = 1.0,
        learn_rating_scale: bool = True,
        thresholds: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        self.levels, self.uses_preferences, self.uses_ratings = levels, preferences, ratings
        if preferences:
            self._tensor("log_temperature", math.log(temperature), learn_temperature)
        if ratings:
            if levels < 2:
                raise ValueError(f"a rating scale needs at least 2 levels, got {levels}")
            if thresholds is None:  # unit spacing, centred on 0
                thresholds = [k - (levels - 2) / 2 for k in range(levels - 1)]
            if len(thresholds) != levels - 1 or np.any(np.diff(thresholds) <= 0):
                raise ValueError(f"need {levels - 1} increasing thresholds, got {thresholds}")
            steps = [_softplus_inverse(float(d)) for d in np.diff(thresholds)]
            self.threshold_first = nn.Parameter(torch.tensor(float(thresholds[0])))
            self.threshold_increments = nn.Parameter(torch.tensor(steps, dtype=torch.float32))
            self._tensor("log_rating_scale", math.log(rating_scale), learn_rating_scale)

    def _tensor(self, name: str, value: float, learnt: bool) -> None:
        t = torch.tensor(value, dtype=torch.float32)
        if learnt:
            self.register_parameter(name, nn.Parameter(t))
        else:
            self.register_buffer(name, t)

    def tensors(self) -> dict[str, Tensor]:
        """Every parameter and buffer by name (what :meth:`loss` reads)."""
        return {**dict(self.named_buffers()), **dict(self.named_parameters())}

    def loss(
        self,
        returns: Tensor,
        preferences: Preferences,
        ratings: Ratings,
        *,
        preference_weight: float = 1.0,
        rating_weight: float = 1.0,
        anchor_weight: float = 0.0,
        anchor_center: float = 0.0,
        tensors: Mapping[str, Tensor] | None = None,
    ) -> Tensor | None:
        """``preference_weight`` · BT + ``rating_weight`` · ordinal + ``anchor_weight`` · 2 ·
        ``anchor_center`` · mean(R̂) on the label-scaled ``returns`` of the bags the labels
        index (the last term's gradient is that of ``anchor_weight`` · m², m the mean return
        over the training bags, with ``anchor_center`` the running estimate of m); the terms
        whose labels are absent (or not used by this head) are left out; ``None`` if all are.
        ``tensors`` replaces the head's own (a member's slice of stacked parameters)."""
        t = self.tensors() if tensors is None else tensors
        loss: Tensor | None = None
        if self.uses_preferences and len(preferences):
            outcome = torch.from_numpy(preferences.outcome)
            a, b = torch.from_numpy(preferences.a), torch.from_numpy(preferences.b)
            bt = bradley_terry_loss(returns[a], returns[b], outcome, t["log_temperature"])
            loss = preference_weight * bt
        if self.uses_ratings and len(ratings):
            theta = ordered_thresholds(t["threshold_first"], t["threshold_increments"])
            rated = returns[torch.from_numpy(ratings.bag)]
            term = rating_weight * ordinal_loss(
                rated, torch.from_numpy(ratings.level), theta, t["log_rating_scale"]
            )
            loss = term if loss is None else loss + term
        if anchor_weight and loss is not None:
            loss = loss + (anchor_weight * 2.0 * anchor_center) * returns.mean()
        return loss

    @torch.no_grad()
    def state(self) -> dict[str, Any]:
        """The head's values (label-scaled units), for the checkpoint's metadata."""
        out: dict[str, Any] = {}
        learnt = {n for n, _ in self.named_parameters()}
        if self.uses_preferences:
            out["preference_temperature"] = float(self.tensors()["log_temperature"].exp())
            out["preference_temperature_learnt"] = "log_temperature" in learnt
        if self.uses_ratings:
            theta = ordered_thresholds(self.threshold_first, self.threshold_increments)
            out["rating_levels"] = self.levels
            out["rating_thresholds"] = [float(v) for v in theta]
            out["rating_scale"] = float(self.tensors()["log_rating_scale"].exp())
            out["rating_scale_learnt"] = "log_rating_scale" in learnt
        return out


# -- training ---------------------------------------------------------------------------


@dataclass(frozen=True)
class FormStep:
    """One optimiser step's form labels: the bags to forward and the labels indexing them."""

    bags: NDArray[np.int64]
    preferences: Preferences
    ratings: Ratings

    def __len__(self) -> int:
        return len(self.preferences) + len(self.ratings)


@dataclass
class FormTraining:
    """What one model's training needs of its form labels (the module docstring's rules).

    Build with :meth:`make`; ``None`` from it means there are none in the training split.
    """

    forms: LabelForms
    head: FormHead
    preference_weight: float
    rating_weight: float
    anchor_weight: float
    anchored_by: str  # "returns", "preferences" or "ratings"
    rng: np.random.Generator
    #: The running mean of the steps' mean predicted return (label-scaled), the anchor's m.
    center: float = 0.0

    @classmethod
    def make(
        cls, config: FormConfig, train: Bags, forms: LabelForms | None, label_scale: float
    ) -> FormTraining | None:
        """The training's form parts, or ``None`` when the training split has no form labels.

        Raises:
            ValueError: a label indexes no bag of its split, or a level is off the scale.
        """
        if forms is None or not len(forms.train):
            return None
        forms.train.check(len(train), forms.levels, "training labels")
        prefs, ratings = len(forms.train.preferences) > 0, len(forms.train.ratings) > 0
        have = train.return_index()
        anchored_by = "returns" if len(have) else "preferences" if prefs else "ratings"
        thresholds = None
        if ratings and len(have):
            quantiles = np.arange(1, forms.levels) / forms.levels
            values = np.quantile(train.returns[have] / label_scale, quantiles)
            thresholds = [float(values[0])]
            for v in values[1:]:  # strictly increasing, however the returns tie
                thresholds.append(max(float(v), thresholds[-1] + 1e-2))
        given_t, given_s = config.preference_temperature, config.rating_temperature
        head = FormHead(
            levels=forms.levels,
            preferences=prefs,
            ratings=ratings,
            temperature=1.0 if given_t is None else given_t,
            learn_temperature=given_t is None and anchored_by == "returns",
            rating_scale=1.0 if given_s is None else given_s,
            learn_rating_scale=given_s is None and anchored_by != "ratings",
            thresholds=thresholds,
        )
        return cls(
            forms,
            head,
            config.preference_weight,
            config.rating_weight,
            0.0 if anchored_by == "returns" else config.anchor_weight,
            anchored_by,
            np.random.default_rng([config.seed, FORM_SEED]),
        )

    def steps(self, return_batches: int, batch_size: int) -> list[FormStep]:
        """This epoch's form labels for each of its S steps (module docstring)."""
        labels = self.forms.train
        n_pairs = len(labels.preferences) if self.head.uses_preferences else 0
        n_ratings = len(labels.ratings) if self.head.uses_ratings else 0
        count = max(return_batches, -(-n_pairs // batch_size), -(-n_ratings // batch_size))
        pairs = np.array_split(self.rng.permutation(n_pairs), count)
        rated = np.array_split(self.rng.permutation(n_ratings), count)
        return [FormStep(*labels.local(p, r)) for p, r in zip(pairs, rated, strict=True)]

    def step_loss(
        self, returns: Tensor, step: FormStep, tensors: Mapping[str, Tensor] | None = None
    ) -> Tensor | None:
        """The step's weighted form loss on the label-scaled returns of ``step.bags``; updates
        the anchor's running mean after it."""
        loss = self.head.loss(
            returns,
            step.preferences,
            step.ratings,
            preference_weight=self.preference_weight,
            rating_weight=self.rating_weight,
            anchor_weight=self.anchor_weight,
            anchor_center=self.center,
            tensors=tensors,
        )
        if self.anchor_weight and len(step.bags):
            self.center += ANCHOR_RATE * (float(returns.detach().mean()) - self.center)
        return loss

    def zero_missing_grads(self) -> None:
        """Gives the head's parameters a zero gradient where a step left them none."""
        for p in self.head.parameters():
            if p.grad is None:
                p.grad = torch.zeros_like(p)

    def val_loss(self, model: MILRewardModel, val: Bags, val_return_mse: float) -> float:
        """The early-stopping criterion: the validation return MSE (where validation bags have
        returns) + the weighted BT and ordinal losses of the validation labels of the kinds
        trained on (no anchor); NaN when there are none of either."""
        from spectator.training.metrics import predict_bags

        labels = self.forms.val
        total = 0.0 if math.isnan(val_return_mse) else val_return_mse
        found = not math.isnan(val_return_mse)
        pairs = labels.preferences if self.head.uses_preferences else Preferences.empty()
        ratings = labels.ratings if self.head.uses_ratings else Ratings.empty()
        if len(pairs) or len(ratings):
            bags, local_pairs, local_ratings = FormLabels(pairs, ratings).local(
                np.arange(len(pairs)), np.arange(len(ratings))
            )
            returns, _ = predict_bags(model, val.subset(bags))
            scaled = torch.from_numpy(returns / model.config.label_scale)
            with torch.no_grad():
                loss = self.head.loss(
                    scaled,
                    local_pairs,
                    local_ratings,
                    preference_weight=self.preference_weight,
                    rating_weight=self.rating_weight,
                )
            assert loss is not None
            total += float(loss)
            found = True
        return total if found else math.nan

    def state(self, model: MILRewardModel, train: Bags) -> dict[str, Any]:
        """What a checkpoint records of the form losses (``training.label_forms``), with the
        mean predicted return of ``model`` over the ``train`` bags (label-scaled)."""
        from spectator.training.metrics import predict_bags

        returns, _ = predict_bags(model, train)
        mean = float(np.mean(returns, dtype=np.float64)) / float(model.config.label_scale)
        return {
            **self.head.state(),
            "train_return_mean": mean if len(train) else None,
            "preference_weight": self.preference_weight,
            "rating_weight": self.rating_weight,
            "anchor_weight": self.anchor_weight,
            "scale_set_by": self.anchored_by,
            "units": "label-scaled returns",
        }


# -- evaluation ---------------------------------------------------------------------------


def pair_accuracy(returns: NDArray[Any], preferences: Preferences) -> float | None:
    """The fraction of the strict (non-tie) pairs whose predicted returns order them as the
    outcome does (a predicted tie counts ½); ``None`` without strict pairs."""
    strict = preferences.outcome != 0.5
    if not strict.any():
        return None
    diff = returns[preferences.a[strict]] - returns[preferences.b[strict]]
    agree = np.where(preferences.outcome[strict] == 1.0, np.sign(diff), -np.sign(diff))
    return float(np.mean((agree + 1) / 2))


def evaluate_forms(
    model: MILRewardModel, bags: Bags, labels: FormLabels, head: FormHead | None = None
) -> dict[str, float | int | None]:
    """Held-out figures of one split's form labels: the number of pairs and the pairwise
    accuracy (:func:`pair_accuracy`), the number of ratings and, with the trained ``head``,
    the fraction rated at their most probable level (``None`` where undefined)."""
    from spectator.training.metrics import predict_bags

    out: dict[str, float | int | None] = {
        "pairs": len(labels.preferences),
        "pair_accuracy": None,
        "ratings": len(labels.ratings),
        "rating_accuracy": None,
    }
    if not len(labels):
        return out
    index, pairs, ratings = labels.local(
        np.arange(len(labels.preferences)), np.arange(len(labels.ratings))
    )
    returns, _ = predict_bags(model, bags.subset(index))
    out["pair_accuracy"] = pair_accuracy(returns, pairs)
    if head is not None and head.uses_ratings and len(ratings):
        t = head.tensors()
        with torch.no_grad():
            theta = ordered_thresholds(t["threshold_first"], t["threshold_increments"])
            scaled = torch.from_numpy(returns[ratings.bag] / model.config.label_scale)
            probs = ordinal_probabilities(scaled, theta, t["log_rating_scale"])
        out["rating_accuracy"] = float(np.mean(probs.argmax(1).numpy() == ratings.level))
    return out
