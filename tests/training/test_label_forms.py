"""Preferences and ratings (training/label_forms.py): the Bradley–Terry and cumulative-link
losses against hand computations, learnt temperatures and thresholds, training from
preferences alone (and mixed with returns and ratings), members trained together against
``train_model``, the split rule for pairs, and reading every kind from a label store."""

from __future__ import annotations

import copy
import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from sqlalchemy import insert
from typer.testing import CliRunner

from benchmarks.label_form_weights import counting
from spectator.cli import app
from spectator.labelstore import PREFERENCES, RATINGS, TASK_SCALES, preference_digest
from spectator.models import ModelConfig, build_model, fit_zscore, load_checkpoint
from spectator.training import label_runs
from spectator.training.bags import Bags
from spectator.training.label_forms import (
    FormHead,
    FormLabels,
    LabelForms,
    Preferences,
    Ratings,
    bradley_terry_loss,
    noiseless_preferences,
    ordered_thresholds,
    ordinal_loss,
    ordinal_probabilities,
    pair_accuracy,
)
from spectator.training.label_runs import (
    MIN_LABELS,
    LabelTrainingError,
    load_label_data,
    pair_split,
    split_of,
)
from spectator.training.member_training import member_configs, train_members
from spectator.training.metrics import (
    affine_mse,
    evaluate_bags,
    evaluate_fit,
    linear_correlation,
    rank_correlation,
)
from spectator.training.mil_training import TrainConfig, train_model
from spectator.training.recipes import label_batch_size

torch.set_num_threads(1)
runner = CliRunner()


def _without_returns(bags: Bags, keep: np.ndarray | None = None) -> Bags:
    """``bags`` with only the returns of ``keep`` (a mask) left as labels."""
    has = np.zeros(len(bags), bool) if keep is None else keep
    returns = np.where(has, bags.returns, np.nan).astype(np.float32)
    return Bags(bags.observations, bags.lengths, returns, bags.rewards, has)


def _model(arch: str, preset: str, train: Bags, seed: int = 0) -> Any:
    config = ModelConfig.from_preset(arch, preset, normaliser=fit_zscore(train.valid_steps()))
    torch.manual_seed(seed)
    return build_model(config)


# -- the losses ---------------------------------------------------------------------------


def test_bradley_terry_loss_and_gradient_match_a_hand_computation() -> None:
    ra = torch.tensor([1.0, 0.2, -0.5], requires_grad=True)
    rb = torch.tensor([0.0, 0.7, -0.5], requires_grad=True)
    outcome = torch.tensor([1.0, 0.0, 0.5])
    log_t = torch.tensor(math.log(2.0), requires_grad=True)
    loss = bradley_terry_loss(ra, rb, outcome, log_t)
    loss.backward()  # type: ignore[no-untyped-call]

    def sig(z: float) -> float:
        return 1 / (1 + math.exp(-z))

    d = [(a - b) / 2.0 for a, b in zip([1.0, 0.2, -0.5], [0.0, 0.7, -0.5], strict=True)]
    y = [1.0, 0.0, 0.5]
    by_hand = -sum(
        yi * math.log(sig(di)) + (1 - yi) * math.log(1 - sig(di))
        for di, yi in zip(d, y, strict=True)
    )
    assert float(loss.detach()) == pytest.approx(by_hand / 3, rel=1e-6)
    assert float(loss.detach()) == pytest.approx(
        (-math.log(sig(0.5)) - math.log(sig(0.25)) + math.log(2)) / 3
    )
    grad_a = [(sig(di) - yi) / (2.0 * 3) for di, yi in zip(d, y, strict=True)]
    assert ra.grad is not None and rb.grad is not None and log_t.grad is not None
    torch.testing.assert_close(ra.grad, torch.tensor(grad_a))
    torch.testing.assert_close(rb.grad, -torch.tensor(grad_a))
    grad_log_t = -sum((sig(di) - yi) * di for di, yi in zip(d, y, strict=True)) / 3
    assert float(log_t.grad) == pytest.approx(grad_log_t, rel=1e-5)
    assert float(log_t.grad) != 0.0


def test_ordinal_thresholds_stay_ordered_and_probabilities_sum_to_one() -> None:
    first = torch.tensor(-0.3, requires_grad=True)
    increments = torch.tensor([-4.0, 0.0, 2.5], requires_grad=True)  # any real numbers
    theta = ordered_thresholds(first, increments)
    assert theta.shape == (4,) and bool((theta[1:] > theta[:-1]).all())
    log_s = torch.tensor(math.log(0.7), requires_grad=True)
    returns = torch.tensor([-60.0, -1.0, 0.0, 0.4, 2.0, 60.0], requires_grad=True)
    probs = ordinal_probabilities(returns, theta, log_s)
    assert probs.shape == (6, 5) and bool((probs >= 0).all())
    torch.testing.assert_close(probs.sum(1), torch.ones(6))
    # Each level's probability is the difference of the cumulative sigmoids.
    cumulative = torch.sigmoid((theta[None, :] - returns[:, None]) / 0.7)  # P(y <= k)
    edges = torch.cat([torch.zeros(6, 1), cumulative, torch.ones(6, 1)], 1)
    torch.testing.assert_close(probs, edges[:, 1:] - edges[:, :-1], atol=1e-6, rtol=1e-5)
    # The loss is -log P(level); finite gradients even far outside the thresholds.
    level = torch.tensor([0, 1, 2, 2, 3, 4])
    loss = ordinal_loss(returns, level, theta, log_s)
    expected = -torch.log(probs[torch.arange(6), level].clamp(min=1e-30)).mean()
    assert float(loss.detach()) == pytest.approx(float(expected.detach()), rel=1e-4)
    loss.backward()  # type: ignore[no-untyped-call]
    for t in (first, increments, log_s, returns):
        assert t.grad is not None and bool(torch.isfinite(t.grad).all())
    # A middle level with the bag's return far outside is unlikely, not log 0.
    far = ordinal_loss(torch.tensor([60.0]), torch.tensor([1]), theta, log_s).detach()
    assert math.isfinite(float(far)) and float(far) > 50


def _fit(head: FormHead, returns: torch.Tensor, prefs: Preferences, ratings: Ratings) -> None:
    optimiser = torch.optim.Adam(head.parameters(), lr=0.05)
    for _ in range(400):
        loss = head.loss(returns, prefs, ratings)
        assert loss is not None
        optimiser.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()


def test_the_temperature_thresholds_and_scale_are_learnt() -> None:
    rng = np.random.default_rng(0)
    r = rng.normal(size=60).astype(np.float32)
    returns = torch.from_numpy(r)
    # Preferences from a Bradley–Terry labeller with τ = 0.5.
    a, b = rng.integers(0, 60, 4000), rng.integers(0, 60, 4000)
    a, b = a[a != b], b[a != b]
    p_a = 1 / (1 + np.exp(-(r[a] - r[b]) / 0.5))
    prefs = Preferences.of(a, b, (rng.random(len(a)) < p_a).astype(np.float32))
    head = FormHead(preferences=True, ratings=False, learn_temperature=True)
    _fit(head, returns, prefs, Ratings.empty())
    assert head.state()["preference_temperature"] == pytest.approx(0.5, rel=0.15)
    # Ratings from a cumulative-logit labeller: thresholds (-0.5, 0.7), scale 0.2.
    bag = rng.integers(0, 60, 3000)
    noisy = r[bag] + 0.2 * rng.logistic(size=len(bag))
    level = np.searchsorted(np.array([-0.5, 0.7]), noisy)
    head = FormHead(preferences=False, ratings=True, levels=3, learn_rating_scale=True)
    _fit(head, returns, Preferences.empty(), Ratings.of(bag, level))
    state = head.state()
    assert state["rating_thresholds"] == pytest.approx([-0.5, 0.7], abs=0.1)
    assert state["rating_scale"] == pytest.approx(0.2, rel=0.3)
    # Fixed: a buffer, not a parameter.
    fixed = FormHead(preferences=True, ratings=False, temperature=2.0, learn_temperature=False)
    assert not list(fixed.parameters()) and fixed.state()["preference_temperature"] == 2.0


def test_the_scale_free_metrics() -> None:
    x = np.array([0.0, 1.0, 1.0, 2.0, 5.0])
    assert rank_correlation(x, x**3 + 7) == pytest.approx(1.0)
    assert rank_correlation(x, -x) == pytest.approx(-1.0)
    assert linear_correlation(x, 3 * x - 1) == pytest.approx(1.0)
    assert linear_correlation(x, np.ones(5)) is None
    assert affine_mse(x, 3 * x - 1) == pytest.approx(0.0, abs=1e-12)
    assert affine_mse(np.ones(5), x) == pytest.approx(np.var(x))
    prefs = Preferences.of([0, 1, 2, 3], [1, 2, 3, 4], [0.0, 1.0, 0.5, 0.0])
    assert pair_accuracy(x, prefs) == pytest.approx((1 + 0.5 + 1) / 3)  # 1 ~ 2: a predicted tie


# -- training ---------------------------------------------------------------------------


def test_preferences_alone_rank_held_out_bags() -> None:
    """Noiseless Bradley–Terry labels of a counting task, no return anywhere: the model ranks
    held-out bags by their true return, and its per-step rewards follow the true ones."""
    train, val, test = counting(150, 0), counting(30, 1), counting(50, 2)
    rng = np.random.default_rng(0)
    forms = LabelForms(
        FormLabels(noiseless_preferences(train.returns, 300, rng)),
        FormLabels(noiseless_preferences(val.returns, 80, rng)),
    )
    model = _model("csc", "toy", train)
    before = evaluate_fit(model, test)
    config = TrainConfig(lr=1e-2, batch_size=32, max_epochs=15, patience=20)
    result = train_model(model, _without_returns(train), _without_returns(val), config, forms=forms)
    fit = evaluate_fit(model, test)
    assert fit.return_spearman is not None and fit.return_spearman > 0.85, (before, fit)
    assert fit.reward_spearman is not None and fit.reward_spearman > 0.5, fit  # reported
    assert fit.reward_pearson is not None and fit.reward_affine_mse is not None
    held_out = noiseless_preferences(test.returns, 200, np.random.default_rng(1))
    accuracy = pair_accuracy(_predicted(model, test), held_out)
    assert accuracy is not None and accuracy > 0.85
    # The scale: τ fixed at 1 (no return labels); the val criterion is the BT loss alone.
    assert result.label_forms is not None
    assert result.label_forms["scale_set_by"] == "preferences"
    assert result.label_forms["preference_temperature"] == 1.0
    assert not result.label_forms["preference_temperature_learnt"]
    mean = result.label_forms["train_return_mean"]  # the anchor: R - mean is centred
    assert mean == pytest.approx(float(_predicted(model, train).mean()), rel=1e-5)
    assert math.isnan(result.best_val_return_mse) and 0 < result.best_val_loss < math.log(2)
    assert math.isnan(evaluate_bags(model, _without_returns(test)).return_mse)


def _predicted(model: Any, bags: Bags) -> np.ndarray:
    from spectator.training.metrics import predict_bags

    return predict_bags(model, bags)[0]


def test_returns_preferences_and_ratings_train_together() -> None:
    """Returns on a third of the training bags, preferences and ratings on all: the return
    MSE falls, τ and the rating scale are learnt (returns set the scale), the thresholds stay
    ordered, and the bags without a return never enter the return loss."""
    train, val = counting(120, 3), counting(30, 4)
    rng = np.random.default_rng(2)
    level = np.digitize(train.returns, [2.5, 6.5])
    forms = LabelForms(
        FormLabels(
            noiseless_preferences(train.returns, 200, rng), Ratings.of(np.arange(120), level)
        ),
        FormLabels(noiseless_preferences(val.returns, 40, rng)),
    )
    keep = np.arange(120) % 3 == 0
    model = _model("csc", "toy", train)
    before = evaluate_bags(model, val).return_mse
    config = TrainConfig(lr=1e-2, batch_size=16, max_epochs=8, patience=20)
    result = train_model(model, _without_returns(train, keep), val, config, forms=forms)
    assert evaluate_bags(model, val).return_mse < 0.5 * before
    state = result.label_forms
    assert state is not None and state["scale_set_by"] == "returns"
    assert state["preference_temperature_learnt"] and state["rating_scale_learnt"]
    assert state["preference_temperature"] != 1.0 and state["anchor_weight"] == 0.0
    thresholds = state["rating_thresholds"]
    assert len(thresholds) == 2 and thresholds[0] < thresholds[1]
    # The criterion is the validation return MSE + the BT loss of the validation pairs.
    best = result.history[result.best_epoch]
    assert best.val_loss > best.val_return_mse > 0 and all(
        math.isfinite(h.train_loss) for h in result.history
    )


@pytest.mark.parametrize(
    ("arch", "preset", "kinds"),
    [("csc", "nav2d", "preferences"), ("emb", "toy", "all"), ("csc", "toy", "few pairs")],
)
def test_members_trained_together_equal_train_model_on_label_forms(
    arch: str, preset: str, kinds: str
) -> None:
    """Two epochs of preferences only (nav2d: dropout in both forwards), of returns with
    preferences and ratings, and of returns with 3 pairs (steps without a pair, whose form
    parameters step on a zero gradient): each member as ``train_model`` trains it alone."""
    train, val = counting(40, 5), counting(12, 6)
    rng = np.random.default_rng(3)
    ratings = Ratings.of(np.arange(0, 40, 2), np.digitize(train.returns[::2], [2.5, 6.5]))
    forms = LabelForms(
        FormLabels(
            noiseless_preferences(train.returns, 3 if kinds == "few pairs" else 50, rng),
            ratings if kinds == "all" else Ratings.empty(),
        ),
        FormLabels(noiseless_preferences(val.returns, 20, rng)),
    )
    keep = {"preferences": None, "all": np.arange(40) % 4 == 0, "few pairs": np.ones(40, bool)}[
        kinds
    ]
    train_bags = _without_returns(train, keep)
    val_bags = _without_returns(val) if kinds == "preferences" else val
    recipe = TrainConfig(
        lr=3e-3, batch_size=8, max_epochs=2, patience=5, weight_decay=1e-4, anchor_weight=0.1
    )
    configs = member_configs(recipe, [0, 1])
    models = [_model(arch, preset, train, seed=10 + k) for k in range(2)]
    alone = [copy.deepcopy(m) for m in models]
    alone_results = [
        train_model(m, train_bags, val_bags, c, forms=forms)
        for m, c in zip(alone, configs, strict=True)
    ]
    together = train_members(models, [train_bags] * 2, [val_bags] * 2, configs, forms=[forms] * 2)
    for a, b in zip(models, alone, strict=True):
        for (name, p), q in zip(a.named_parameters(), b.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=2e-4, atol=2e-5, msg=name)
    for r, a_r in zip(together, alone_results, strict=True):
        assert r.best_val_loss == pytest.approx(a_r.best_val_loss, rel=1e-4)
        assert [h.train_loss for h in r.history] == pytest.approx(
            [h.train_loss for h in a_r.history], rel=1e-4
        )
        assert r.label_forms is not None and a_r.label_forms is not None
        for key, value in a_r.label_forms.items():
            if isinstance(value, float | list):
                assert r.label_forms[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key


def test_training_needs_labels_of_a_kind_it_can_watch() -> None:
    train, val = counting(20, 7), counting(6, 8)
    forms = LabelForms(
        FormLabels(noiseless_preferences(train.returns, 30, np.random.default_rng(0)))
    )
    model = _model("csc", "toy", train)
    config = TrainConfig(max_epochs=1)
    with pytest.raises(ValueError, match="validation split has no label"):
        train_model(model, _without_returns(train), _without_returns(val), config, forms=forms)
    with pytest.raises(ValueError, match="no label"):
        train_model(model, _without_returns(train), val, config)
    bad = LabelForms(FormLabels(Preferences.of([0], [99], [1.0])), FormLabels())
    with pytest.raises(ValueError, match="refer to bag 99"):
        train_model(model, train, val, config, forms=bad)


# -- from the label store ------------------------------------------------------------------


def _ids(split: str, n: int, prefix: str) -> list[str]:
    """The first ``n`` ids ``{prefix}-{i}`` whose split is ``split``."""
    out, i = [], 0
    while len(out) < n:
        if split_of(f"{prefix}-{i}") == split:
            out.append(f"{prefix}-{i}")
        i += 1
    return out


def test_the_split_rule_for_pairs() -> None:
    tr, va, te = _ids("train", 2, "x"), _ids("val", 2, "x"), _ids("test", 2, "x")
    assert pair_split(tr[0], tr[1]) == "train"
    assert pair_split(tr[0], va[0]) == pair_split(va[0], tr[0]) == "val"
    assert pair_split(va[0], va[1]) == "val"
    for other in (tr[0], va[0], te[1]):
        assert pair_split(te[0], other) == pair_split(other, te[0]) == "test"


class _Store:
    """Episodes, returns, preferences and ratings written through the labelstore tables."""

    def __init__(self, label_store: Any, task: str = "counting") -> None:
        self.store, self.task, self.n = label_store, task, 0
        label_store.add_task(task, 3)

    def episodes(self, ids: list[str], rng: np.random.Generator, *, labelled: bool) -> None:
        for episode_id in ids:
            prefix, number = episode_id.rsplit("-", 1)
            t = int(rng.integers(4, 10))
            x = rng.normal(size=(t, 3)).astype(np.float32)
            rewards = rng.random(t).astype(np.float32)
            self.store.add_episodes(
                self.task, [(x, rewards)], prefix=prefix, start=int(number), labelled=labelled
            )

    def prefer(self, a: str, b: str, preferred: str = "a", source: str = "human") -> None:
        self.n += 1
        with self.store.engine.begin() as conn:
            conn.execute(
                insert(PREFERENCES).values(
                    preference_id=f"p{self.n}", task=self.task, episode_a=a, episode_b=b,
                    preferred=preferred, source=source,
                    digest=preference_digest(self.task, a, b, preferred, source),
                    created_at=time.time(),
                )
            )  # fmt: skip

    def rate(self, episode_id: str, rating: int, scale: list[str] | None = None) -> None:
        with self.store.engine.begin() as conn:
            if scale is not None:
                conn.execute(
                    insert(TASK_SCALES).values(
                        task=self.task, scale=json.dumps(scale), created_at=time.time()
                    )
                )
            conn.execute(
                insert(RATINGS).values(
                    episode_id=episode_id, task=self.task, rating=rating, source="human",
                    created_at=time.time(),
                )
            )  # fmt: skip


def test_load_label_data_reads_every_kind_and_splits_pairs_by_their_episodes(
    label_store: Any, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = _Store(label_store)
    tr, va, te = _ids("train", 8, "ep"), _ids("val", 3, "ep"), _ids("test", 3, "ep")
    store.episodes(tr[:4] + va[:1] + te[:1], rng, labelled=True)  # returns
    store.episodes(tr[4:] + va[1:] + te[1:], rng, labelled=False)
    store.prefer(tr[4], tr[5])  # train
    store.prefer(tr[0], tr[6], "tie")  # train
    store.prefer(tr[0], va[1], "b")  # val: borrows train episode tr[0]
    store.prefer(va[1], va[2])  # val
    store.prefer(te[1], tr[7])  # test: borrows tr[7]
    store.prefer(va[0], te[2])  # test: borrows va[0]
    store.rate(tr[7], 2, scale=["awful", "bad", "fine", "great"])  # train, no return
    store.rate(va[2], 0)  # val
    store.rate(te[0], 3)  # test, with a return
    data = load_label_data(label_store.url, "counting")
    assert data.kinds() == {"return": 6, "preference": 6, "rating": 3}
    assert data.kind_splits()["preference"] == {"train": 2, "val": 2, "test": 2}
    assert data.scale == ("awful", "bad", "fine", "great")
    assert data.forms is not None and data.forms.levels == 4
    # Train: its 4 return episodes first, then tr[4..7] (pairs and the rating); no borrowing.
    assert len(data.train) == 8 and data.train.has_return is not None
    assert data.train.has_return.tolist() == [True] * 4 + [False] * 4
    assert np.isnan(data.train.returns[4:]).all()
    # Val: va[0] (return), va[1], va[2] own, then tr[0] borrowed without its return.
    assert len(data.val) == 4 and data.val.has_return.tolist() == [True, False, False, False]  # type: ignore[union-attr]
    # Test: te[0] (return), te[1], te[2], then borrowed tr[7] and va[0].
    assert len(data.test) == 5 and int(data.test.has_return.sum()) == 1  # type: ignore[union-attr]

    def obs(bags: Bags, i: int) -> np.ndarray:
        return bags.observations[i, : bags.lengths[i]]

    episodes = label_runs.read_task_episodes(label_store.engine, "counting")
    val_pairs = data.forms.val.preferences
    assert val_pairs.outcome.tolist() == [0.0, 1.0]
    np.testing.assert_array_equal(obs(data.val, int(val_pairs.a[0])), episodes[tr[0]])
    np.testing.assert_array_equal(obs(data.val, int(val_pairs.b[0])), episodes[va[1]])
    assert data.forms.train.preferences.outcome.tolist() == [1.0, 0.5]
    train_rated = data.forms.train.ratings
    assert train_rated.level.tolist() == [2]
    np.testing.assert_array_equal(obs(data.train, int(train_rated.bag[0])), episodes[tr[7]])
    # No test or validation episode is a training bag.
    train_obs = {obs(data.train, i).tobytes() for i in range(len(data.train))}
    for episode_id in va + te:
        assert episodes[episode_id].tobytes() not in train_obs
    record = data.record()
    assert record["labels"] == 15 and record["labels_by_kind"]["preference"] == 6
    assert data.training_labels() == 4  # train: 4 returns, 2 pairs, 1 rating (8 bags)
    assert "6 returns, 6 preferences, 3 ratings (15 labels)" in data.describe()
    # A return-only read (what a retrain gates on) keeps the bags of before.
    monkeypatch.setattr(label_runs, "MIN_LABELS", 1)  # 6 returns alone are too few
    returns_only = load_label_data(label_store.url, "counting", kinds=("return",))
    assert returns_only.forms is None and returns_only.train.has_return is None
    assert len(returns_only.train) == 4 and returns_only.record()["labels"] == 6
    assert returns_only.training_labels() == 4


def test_min_labels_counts_every_kind_and_a_bad_rating_is_refused(
    label_store: Any, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = _Store(label_store)
    tr, va, te = _ids("train", 6, "e"), _ids("val", 2, "e"), _ids("test", 2, "e")
    store.episodes(tr + va + te, rng, labelled=False)
    for a, b in [(tr[0], tr[1]), (tr[2], tr[3]), (tr[4], tr[5]), (va[0], va[1]), (te[0], te[1])]:
        store.prefer(a, b)
    with pytest.raises(LabelTrainingError, match=f"5 labels .* at least {MIN_LABELS}"):
        load_label_data(label_store.url, "counting")
    for episode_id in tr[:5]:
        store.rate(episode_id, 1)
    data = load_label_data(label_store.url, "counting")  # 5 preferences + 5 ratings
    assert data.kinds() == {"return": 0, "preference": 5, "rating": 5} and not data.labels
    assert data.train.has_return is not None and not data.train.has_return.any()
    # a user task's batch follows the 5 training ratings (each batch holds B of each kind),
    # not the 6 training bags the labels refer to
    assert data.kind_splits()["rating"]["train"] == 5 and len(data.train) == 6
    assert data.training_labels() == 5

    real = label_runs.read_task_ratings

    def off_scale(engine: Any, task: str) -> list[Any]:
        return [*real(engine, task), label_runs.TaskRating(tr[5], 7, "human")]

    monkeypatch.setattr(label_runs, "read_task_ratings", off_scale)
    with pytest.raises(LabelTrainingError, match="rated 7, off the task's scale"):
        load_label_data(label_store.url, "counting")


def test_a_store_with_only_preferences_trains_from_the_command_line(
    label_store: Any, rng: np.random.Generator, tmp_path: Path
) -> None:
    store = _Store(label_store)
    tr, va, te = _ids("train", 16, "q"), _ids("val", 4, "q"), _ids("test", 4, "q")
    store.episodes(tr + va + te, rng, labelled=False)
    for group in (tr, va, te):
        for a, b in itertools.pairwise(group):
            store.prefer(a, b, "a" if rng.random() < 0.5 else "b")
    out = tmp_path / "runs"
    result = runner.invoke(
        app,
        [
            "train", "--task", "counting", "--model", "csc", "--labels", label_store.url,
            "--out", str(out), "--max-epochs", "2", "--quiet", "--preference-weight", "2",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "0 returns, 21 preferences, 0 ratings (21 labels)" in result.output
    assert "pair accuracy" in result.output
    run = out / "counting" / "csc" / "r00"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["test_return_mse"] is None and metrics["val_return_mse"] is None
    assert metrics["test_pair_accuracy"] is not None and metrics["val_loss"] is not None
    assert metrics["data"]["labels_by_kind"] == {"return": 0, "preference": 21, "rating": 0}
    checkpoint = load_checkpoint(run / "model.safetensors")
    forms = checkpoint.metadata["training"]["label_forms"]
    assert forms["preference_weight"] == 2.0 and forms["scale_set_by"] == "preferences"
    assert checkpoint.metadata["training"]["preference_weight"] == 2.0
    # What is served is the model alone: no form parameter among its weights.
    assert not any("temperature" in name for name in checkpoint.model.state_dict())
    refused = runner.invoke(
        app, ["train", "--task", "key", "--model", "csc", "--rating-weight", "2", "--quiet"]
    )
    assert refused.exit_code == 2 and "pass --labels URL" in refused.output


def test_a_user_tasks_batch_follows_its_pairs_not_the_episodes_they_compare(
    label_store: Any, rng: np.random.Generator, tmp_path: Path
) -> None:
    store = _Store(label_store)
    tr, va, te = _ids("train", 40, "m"), _ids("val", 4, "m"), _ids("test", 4, "m")
    store.episodes(tr + va + te, rng, labelled=False)
    for a, b in itertools.combinations(tr, 2):  # 780 training pairs over 40 episodes
        store.prefer(a, b, "a" if rng.random() < 0.5 else "b")
    for group in (va, te):
        for a, b in itertools.pairwise(group):
            store.prefer(a, b)
    out = tmp_path / "runs"
    result = runner.invoke(
        app,
        [
            "train", "--task", "counting", "--model", "csc", "--labels", label_store.url,
            "--out", str(out), "--max-epochs", "1", "--quiet",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    checkpoint = load_checkpoint(out / "counting" / "csc" / "r00" / "model.safetensors")
    # 780 pairs: batches of 16 (40 bags would have made 8)
    assert checkpoint.metadata["training"]["batch_size"] == label_batch_size(780) == 16
