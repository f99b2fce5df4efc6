"""Training hyperparameters per task: :data:`RECIPES`, :func:`recipe_for` and the default recipe
of a user task, :func:`user_task_recipe`.

The paper trained one bag per step (batch size 1) for 150–250 epochs (Early et al. 2022, appendix
tables A1, A7, A12). We train padded batches; in our measurements batch 64 / lr 1e-3 came close to
the paper on Timer and Key. A recipe may be overridden per run from the command line.

A task that is not built-in (a user task, trained from its stored labels) gets
:data:`USER_TASK_RECIPE` with a batch size that grows with the number of training bags
(:func:`label_batch_size`), so a few hundred labels still make a few dozen steps an epoch and
tens of thousands do not make thousands; the epoch limit and early stopping on the validation
return MSE bound the rest. Measured on a toy counting task
(``python -m benchmarks.label_recipe``: reward 1 on every step after a flag was seen, D = 3,
5–20 steps; the model sized by :mod:`spectator.training.label_runs`; seeds 0 and 1; scored on
2,000 held-out episodes, whose return variance is 31.4)::

    labels  batch  best / epochs      held-out return MSE   held-out reward MSE
    300     8      191/200, 196/200   0.00023, 0.00072      0.00037, 0.0011
    1,000   16     41/72, 189/200     0.0005, 8.7e-05       0.0011, 0.00023
    3,000   64     197/200, 196/200   9.6e-05, 8.2e-05      0.00029, 0.00021

25–75 s a run on one core of a shared 2-core machine. docs/guide/retraining.md has the table
in full. At 30,000 labels (``--sizes 30000 --seeds 0``; batch 128) it stopped early at epoch
105 (best 74) after 366 s: held-out return MSE 7.3e-05, reward MSE 0.00057.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from spectator.tasks.registry import TASKS
from spectator.training.mil_training import TrainConfig

__all__ = [
    "BASELINE_EPOCHS",
    "BASELINE_FIELDS",
    "BASELINE_MAX_EPOCHS",
    "BASELINE_OVERRIDES",
    "BASELINE_RESTARTS",
    "RECIPES",
    "USER_TASK_RECIPE",
    "baseline_recipe",
    "label_batch_size",
    "recipe_for",
    "user_task_recipe",
]

# Measured on Timer CSC (seeds 0–3, one core each, two jobs): batch 32 with lr 3e-3 decayed
# by a cosine to 2 % escaped the predict-the-mean plateau where batch 64 / lr 2e-3 had not
# after 40 epochs, and batch 16 learnt more slowly per second. Early stopping still guards.
_NAV = TrainConfig(lr=3e-3, batch_size=32, max_epochs=150, patience=40, min_lr_ratio=0.02)
_TOY = TrainConfig(lr=3e-3, batch_size=32, max_epochs=150, patience=40, min_lr_ratio=0.02)
# The toy encoder has two ReLU units; a unit silent on (nearly) every step never recovers.
# With torch's default start, CSC seeds 3 and 4 failed on Toggle (test return MSE 0.66 against
# 2e-5) and seeds 0, 1, 2 and 4 on Dial (0.28–0.34 against 0.01–0.02). Starting every unit
# active on 90 % of the training steps (training/relu_init.py) fixed all of those and broke
# none of the others tried on Toggle. Dial (reward d + v, linear in what the LSTM must
# carry) still failed on seeds 2 and 6 with units active on 80–92 % of steps, where the
# successes had drifted to 100 %: starting Dial's units active on every step fixed both
# (0.019 and 0.028) and seeds 0 and 4 too (0.018, 0.012). On Push it did not help (3 of 6
# seeds failed at 0.9 against 2 of 6 by default), so Push keeps the default.
_TOGGLE = replace(_TOY, encoder_active=0.9)
_DIAL = replace(_TOY, encoder_active=1.0)
# Push (the reward follows the parity of the pushes so far) is bimodal across seeds: with
# the toy recipe 5 of 10 CSC repeats stalled on a plateau (validation return MSE 1.2–2.3,
# test reward MSE 0.04–0.09 against 0.008–0.012 for the rest; mean 0.038, paper 0.012).
# Trials on the same seeds (`spectator train --task push_switch --model csc` with
# overrides): batch 8 lowered the stalled seeds to 0.009–0.041 at 2–3× the time; lr 1e-2
# at batch 32 to 0.0002–0.034 in the same time (33 s a run); with 300 epochs as well, two
# seeds stayed stalled (0.029, 0.031) and one that had succeeded (3) stalled instead
# (0.135): which seeds stall changes, not that some do. So Push keeps the best of three
# independent starts by validation return MSE (spectator.training.runs), at lr 1e-2.
_PUSH = replace(_TOY, lr=1e-2, restarts=3)

RECIPES: dict[str, TrainConfig] = {
    "toggle_switch": _TOGGLE,
    "push_switch": _PUSH,
    "dial": _DIAL,
    # Timer CSC is bimodal across seeds: ten one-start repeats at 150 epochs reached test
    # reward MSE 0.0005–0.27 (mean 0.098, paper 0.073). Three starts kept by validation return
    # MSE (tried on repeats 0–2, runs/archive/timer-csc-3starts-r00-r02) can pick the wrong
    # one: on repeat 2 the start with the best validation return MSE (0.27, against 0.40 and
    # 0.56) had reward MSE 0.60 (against 0.14 and 0.06), so 0.139 became 0.603. A return fit
    # does not pin down when the treasure turns from −1 to +1. With the epoch limit at 300
    # (as Moving; the cosine decays more slowly, early stopping ends runs at 140–170 epochs)
    # repeat 2 reached 0.011 and repeat 4 0.239 (was 0.223).
    "timer": replace(_NAV, max_epochs=300),
    # Moving CSC was still learning at epoch 150 on every repeat (best epochs 120–149; test
    # reward MSE 0.018–0.135, mean 0.055, paper 0.026). Trials on the two worst repeats
    # (`spectator train --task moving --model csc --first-repeat K` with overrides): 300
    # epochs took repeat 5 from 0.135 to 0.022 and repeat 2 from 0.062 to 0.022 (validation
    # return MSE 14.2 → 3.1; patience was 60 there, but neither waited more than 27 epochs
    # for a better one); lr 1e-2 stalled both on the plateau (0.068, 0.064).
    # At 300 epochs nine of ten repeats reached test reward MSE 0.011–0.042, but repeat 7
    # stalled at 0.103 (validation return MSE 4.5, the worst of the ten; best epoch 235, it
    # stopped at 276), which alone put the mean at 0.030 against the paper's 0.026. On
    # Moving the return fit does identify the reward (the ten repeats' validation return
    # and test reward MSE rank alike), so unlike Timer two starts kept by validation
    # return MSE are safe here. They were: the kept start had the lower test reward MSE in
    # 9 of 10 repeats (repeat 7: 0.103 → 0.020), and the mean went 0.030 → 0.020.
    # Batch 64 at lr 4.24e-3 (≈ 3e-3 · √2: issue 20's larger batches with a scaled learning
    # rate): start 0 alone (`python -m benchmarks.time_to_accuracy --tasks moving --start 0`,
    # seed 0) reaches the bars at epoch 97 against batch 32's 138, at 0.7–0.85× the seconds
    # an epoch: 125 s against 164 s in the benchmark, each run sharing the 2-core machine with
    # the other (the batch-32 run had it to itself for half its time); rerun one after the
    # other with the machine to themselves, 89 s against 179 s (the same epochs, 97 and 138,
    # and final figures: docs/benchmarks.md); 101 s against 214 s in a trial pair.
    # Ten repeats at it (`spectator train --task moving --model csc --repeats 5 --batch-size
    # 64 --lr 0.00424`, repeats 0–4 and 5–9; runs/moving/csc, the batch-32 runs kept in
    # runs/moving/csc/batch32, the shipped moving-csc and moving-ens-csc among them): test
    # reward MSE 0.0247 ± 0.0040 (batch 32: 0.0202 ± 0.0027; paper 0.026), return MSE 2.68 ±
    # 0.22 (2.52 ± 0.22; paper 5.31): still at or below the paper's means, by a smaller margin
    # on the reward (repeats 8 and 9, 0.040 and 0.053, were still improving at the epoch
    # limit: best epochs 281 and 292 of 300; half the steps an epoch of batch 32's).
    "moving": replace(_NAV, max_epochs=300, restarts=2, batch_size=64, lr=4.24e-3),
    "key": replace(_NAV, max_epochs=100),
    "charger": _NAV,
    # ≈12 s an epoch over ~7,800 bags of up to 500 steps (measured): 100 epochs ≈ 20 min.
    "lunar_lander": TrainConfig(
        lr=1e-3, batch_size=32, max_epochs=100, patience=25, min_lr_ratio=0.05
    ),
}


# A user task's recipe, tried on the counting task of `python -m benchmarks.label_recipe` (300,
# 1,000 and 3,000 labels, seeds 0 and 1, the model sized by spectator.training.label_runs).
# With the batch size at train bags / 25 (8, 32, 128) and dropout 0.1 (the nav2d preset's) the
# held-out return MSE was 0.002–0.013 (return variance 31); without dropout (`--dropout 0`)
# 0.0002–0.0009, so the rule-sized models have none. More labels then did not help: at 3,000
# labels, batches of 128 made 19 steps an epoch and 0.0007–0.0009; batches of 64
# (`--set batch_size=64`) 0.0001 on both seeds, at 1,000 labels batches of 16 0.0001–0.0005
# (against 0.0006–0.0007 with 32), while at 300 batches of 16 did worse than 8 (0.0012–0.0023
# against 0.0002–0.0007). Hence train bags / 50: the steps an epoch grow with the data. Most
# runs were still improving slowly at the epoch limit (best epochs 181–199; the cosine decay
# ends there); one stopped early (1,000 labels, batch 16, seed 0: best epoch 41 of 72).
#: A user task's recipe (:func:`user_task_recipe`; the batch size is :func:`label_batch_size`'s).
USER_TASK_RECIPE = TrainConfig(
    lr=3e-3, batch_size=32, max_epochs=200, patience=30, min_lr_ratio=0.05
)


# The baselines' paper figures are far looser than CSC's (e.g. Timer reward MSE 0.263 for the
# Instance Space LSTM against 0.073), and compute is what limits the sweep: the other
# architectures train for 100 epochs on the tasks whose recipe allows more, with one start
# except on the tasks listed here (Push: its baselines stalled like its CSC repeats).
BASELINE_MAX_EPOCHS = 100
BASELINE_RESTARTS: dict[str, int] = {"push_switch": 3}
# Tasks whose baselines train longer than BASELINE_MAX_EPOCHS (within their task's limit).
# At 100 epochs the Embedding and Instance Space LSTMs were still improving when the limit
# stopped them (best epochs 92–99 on Dial, 73–98 on Moving and Charger) and missed their
# paper figures there (Dial emb return MSE 2.36 against 0.43 ± 0.08; Moving emb and ins
# return, Charger emb and ins reward). Not Moving's full 300: a 300-epoch Moving run costs
# 5–8 minutes of a core, and ten of them did not fit the session that trained these.
# At 150 (five repeats each): Dial emb return 2.36 → 1.27 (still missed; a 300-epoch trial
# of repeat 0 reached 0.93, best epoch 267), Dial ins reward 0.031 → 0.018, Moving emb
# return 14.6 → 12.6, Moving ins return 15.5 → 14.7 (missed), Charger emb reward 0.148 →
# 0.014 and ins reward 0.0093 → 0.0048.
BASELINE_EPOCHS: dict[str, int] = {"dial": 150, "moving": 150, "charger": 150}
# Fields one baseline trains with in place of its task's. Toggle's reward switch · v needs
# a unit that is off while the switch is: the 90 % active start tuned for CSC left the
# Instance Space NN's repeat 0 on a plateau (test return MSE 0.31, all three of three
# starts tried), torch's default start left two of five there (0.67, 3.9), starting the
# units active on half the steps fitted all five (test return MSE ≤ 2e-7).
# Dial's Embedding Space LSTM learns slowly, not wrongly (repeat 0: train and validation
# loss fall together to 1.2 and 1.5 at epoch 150). Trials on repeat 0 (test return MSE
# 1.28 with the task's lr 3e-3 and 150 epochs): 400 epochs → 0.88, lr 1e-2 → 0.63, lr 1e-2
# with 300 epochs and patience 60 → 0.27 (best epoch 289); the last is its recipe.
# Dial's Instance Space NN keeps the shared recipe: its test return MSE (5.75 ± 0.22, paper
# 5.49 ± 0.16) sits above the least-squares additive fit of the same splits (5.60,
# training/memoryless_fit.py) but no trial closed the gap: lr 1e-3 → 6.10, lr 3e-4 → 7.16,
# patience 100 → the same, 300 epochs → 5.68, three starts → 5.67 (means of five); lr 1e-2
# with 300 epochs → 5.99 and 4.96 on repeats 0 and 1 (against 6.08 and 4.92); 300 epochs
# with three starts → 6.03 and 6.02 on repeats 0 and 3 (against 6.08 and 6.05).
# Moving's Instance Space LSTM was still improving at 150 epochs (best epochs 117–146; test
# return MSE 14.7 ± 1.0 against the paper's 11.1 ± 1.2, reward MSE 0.075 against 0.069 ±
# 0.005) and again at 300 (best epochs 293–299 on three of five; return 8.6 ± 2.0, reward
# 0.080 ± 0.019: repeats 0 and 1 fitted returns better while their reward MSE rose to
# 0.105 and 0.135, repeat 4, the furthest along, reached 3.3 and 0.023): 500 epochs.
BASELINE_OVERRIDES: dict[tuple[str, str], dict[str, Any]] = {
    ("toggle_switch", "isnn"): {"encoder_active": 0.5},
    ("dial", "emb"): {"lr": 1e-2, "max_epochs": 300, "patience": 60},
    ("moving", "ins"): {"max_epochs": 500},
}


# Fields the baselines of a task keep where its CSC recipe has since moved: Moving's baselines
# were trained (and met their figures) at batch 32, lr 3e-3, before its CSC recipe went to 64.
BASELINE_FIELDS: dict[str, dict[str, Any]] = {"moving": {"batch_size": 32, "lr": 3e-3}}


def baseline_recipe(task: str) -> TrainConfig:
    """The recipe the baselines of ``task`` share, before :data:`BASELINE_OVERRIDES`: the
    task's with :data:`BASELINE_FIELDS`, the epoch limit capped and the baselines' number of
    starts."""
    base = replace(RECIPES[task], **BASELINE_FIELDS.get(task, {}))
    return replace(
        base,
        max_epochs=min(base.max_epochs, BASELINE_EPOCHS.get(task, BASELINE_MAX_EPOCHS)),
        restarts=BASELINE_RESTARTS.get(task, 1),
    )


def label_batch_size(train_labels: int) -> int:
    """The batch size of a user task's recipe for ``train_labels`` training labels of the most
    numerous kind (:meth:`~spectator.training.label_runs.LabelData.training_labels`: with
    return labels alone, the training bags): the power of two nearest ``train_labels / 50``
    within [8, 128] (8 up to 565 labels, 16 at 800, 64 at 2,400, 128 from 4,500 on), so that
    the steps an epoch grow with the data (29 at 232 labels, 50 at 800, 38 at 2,400, 188 at
    24,000). A batch holds that many labels of each kind (:class:`~spectator.training.
    label_forms.FormTraining`: an epoch is as many steps as the most numerous kind needs), so
    the count is of labels, not of the bags they refer to: 2,000 pairs over 4,000 episodes
    make 32-pair batches, not 64."""
    if train_labels < 1:
        return USER_TASK_RECIPE.batch_size
    return int(min(128, max(8, 2 ** round(math.log2(train_labels / 50)))))


def user_task_recipe(train_labels: int | None = None) -> TrainConfig:
    """:data:`USER_TASK_RECIPE`, its batch size from :func:`label_batch_size` when the number of
    training labels is known."""
    if train_labels is None:
        return USER_TASK_RECIPE
    return replace(USER_TASK_RECIPE, batch_size=label_batch_size(train_labels))


def recipe_for(
    task: str, arch: str = "csc", *, labels: int | None = None, **overrides: Any
) -> TrainConfig:
    """The task's recipe for ``arch`` with any non-``None`` overrides applied.

    A built-in task has its entry of :data:`RECIPES` (the baselines' rules for other
    architectures); any other name is a user task, which gets :func:`user_task_recipe` for
    ``labels`` training labels of the most numerous kind (the same for every architecture).
    """
    if task not in RECIPES:
        if task in TASKS:
            raise KeyError(f"no training recipe for task {task!r}: known {', '.join(RECIPES)}")
        base = user_task_recipe(labels)
    elif arch != "csc":
        base = replace(baseline_recipe(task), **BASELINE_OVERRIDES.get((task, arch), {}))
    else:
        base = RECIPES[task]
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
