"""K reward models trained as one batched model: :func:`train_members`.

Each member is an ordinary :class:`~spectator.models.MILRewardModel` with its own
initialisation, its own training and validation bags (its own split, as the paper's repeats,
or one shared split, as an ensemble), its own seed (batch order, dropout masks) and its own
early stopping. What they share is every step's arithmetic: their weights are stacked on a
leading member axis, so one step runs

- the encoder and head layers of all members as batched matrix products (``baddbmm`` over
  the member axis), each member on its own batch of bags;
- the members' LSTM input products as one batched product, then, for up to
  :data:`KERNEL_MAX_MEMBERS` members on the CPU, their recurrences in one compiled loop
  (:mod:`spectator.models.lstm_kernel`, as ``train_model``'s forward runs it); otherwise one
  ``nn.LSTM`` for all members, whose weights are the members' weights laid out
  block-diagonally (gate by gate), so member k's hidden units see only member k's inputs
  and units (above
  :data:`BLOCK_DIAGONAL_MAX` hidden units in all, the members' LSTMs run one after another);
- one backward pass, with the loss the sum of the members' own losses, so each member gets
  exactly its own gradient;
- Adam, gradient clipping (per member: each member's gradient norm) and the learning-rate
  schedule elementwise per member, with per-member step counts, so a member whose batches are
  over, or that has stopped early, is left untouched.

A member trained here follows the same arithmetic as :func:`spectator.training.mil_training.
train_model` would give it alone with the same seed (batch order from
``numpy.random.default_rng(seed)``, dropout masks from a torch generator seeded with ``seed``,
``encoder_active`` calibration): the results agree to float rounding (tests hold them
together). Members that stopped are dropped from the stacked step, so the step gets cheaper
as they finish.

With label forms (``forms``: each member's :class:`~spectator.training.label_forms.LabelForms`)
each member's steps are those :func:`train_model` would take (return batch, then the step's
preference and rating bags, forwarded as a second stacked batch); each member's form
parameters (BT temperature, ordinal thresholds and scale) are stacked beside its weights,
as ``forms.<name>``, clipped with them and stepped by Adam without weight decay, as
``train_model`` does. Members must then all use the same kinds of labels.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import functional_call

from spectator.models import MILRewardModel, lstm_kernel
from spectator.models.mil_reward_model import FastDropout
from spectator.models.relu_dropout import relu_dropout
from spectator.training.bags import Bags
from spectator.training.label_forms import FormHead, FormStep, FormTraining, LabelForms
from spectator.training.mil_training import (
    EpochLog,
    TrainConfig,
    TrainResult,
    _check_labels,
    _lr_at,
    huber_delta,
    return_batches,
    return_error_loss,
    val_return_loss,
)
from spectator.training.relu_init import calibrate_encoder

__all__ = [
    "BLOCK_DIAGONAL_MAX",
    "KERNEL_MAX_MEMBERS",
    "MemberEpoch",
    "member_configs",
    "train_members",
]

#: Above this many hidden units over all members, the LSTMs run one member after another.
BLOCK_DIAGONAL_MAX = 64
#: Up to this many members the recurrence runs in the compiled loop, above it in the joint
#: block-diagonal LSTM: the loop's cost grows with the members (1.3 ms forward and backward
#: for one member's batch of 32 × 100 steps, 11 ms for ten), the joint LSTM's much less
#: (1.9 ms for one, 6.1 ms for ten; one thread, best of seven rounds).
KERNEL_MAX_MEMBERS = 2

_SHARED_FIELDS = ("lr", "batch_size", "max_epochs", "patience", "weight_decay", "min_lr_ratio",
                  "grad_clip", "encoder_active", "forget_bias", "threads", "preference_weight",
                  "rating_weight", "preference_temperature", "rating_temperature",
                  "anchor_weight")  # fmt: skip
_FORMS = "forms."  # the prefix of the form parameters in the stack
_BETAS, _EPS = (0.9, 0.999), 1e-8  # torch.optim.Adam's defaults, as train_model uses


@dataclass(frozen=True)
class MemberEpoch:
    """What ``on_epoch`` receives after each epoch of a member: its index, log and result."""

    member: int
    log: EpochLog
    result: TrainResult


def _layers(seq: nn.Sequential) -> list[tuple[str, FastDropout | None]]:
    """``(linear name, dropout after it)`` for each Linear of an MLP, in order."""
    out: list[tuple[str, FastDropout | None]] = []
    modules = list(seq.named_children())
    for i, (name, module) in enumerate(modules):
        if isinstance(module, nn.Linear):
            dropout = next(
                (m for _, m in modules[i + 1 : i + 3] if isinstance(m, FastDropout)), None
            )
            out.append((name, dropout))
    return out


class _Stack:
    """The members' parameters stacked on a leading axis, with per-member Adam state; with
    ``heads``, each member's form parameters too (``forms.<name>``, no weight decay)."""

    def __init__(
        self, models: Sequence[MILRewardModel], heads: Sequence[FormHead] | None = None
    ) -> None:
        self.models = list(models)
        self.heads = list(heads or [])
        first = self.models[0]
        self.names = [n for n, _ in first.named_parameters()]
        for m in self.models[1:]:
            if type(m) is not type(first) or [n for n, _ in m.named_parameters()] != self.names:
                raise ValueError("members must share one architecture and size")
            for (n, p), q in zip(first.named_parameters(), m.parameters(), strict=True):
                if p.shape != q.shape:
                    raise ValueError(f"members differ in the shape of {n}")
        self.params = {
            n: torch.stack([dict(m.named_parameters())[n].detach() for m in self.models])
            .clone()
            .requires_grad_(True)
            for n in self.names
        }
        if self.heads:
            names = [n for n, _ in self.heads[0].named_parameters()]
            for h in self.heads[1:]:
                if [n for n, _ in h.named_parameters()] != names:
                    raise ValueError("members trained on label forms must share their kinds")
            for n in names:
                self.params[_FORMS + n] = (
                    torch.stack([dict(h.named_parameters())[n].detach() for h in self.heads])
                    .clone()
                    .requires_grad_(True)
                )
        self.exp_avg = {n: torch.zeros_like(p) for n, p in self.params.items()}
        self.exp_avg_sq = {n: torch.zeros_like(p) for n, p in self.params.items()}
        self.steps = np.zeros(len(self.models), np.int64)

    def member_state(self, k: int) -> dict[str, Tensor]:
        return {n: p[k].detach().clone() for n, p in self.params.items()}

    def write_back(self, k: int) -> None:
        """Copies member k's stacked weights into its own model."""
        with torch.no_grad():
            for n, p in self.models[k].named_parameters():
                p.copy_(self.params[n][k])
            if self.heads:
                for n, p in self.heads[k].named_parameters():
                    p.copy_(self.params[_FORMS + n][k])

    def head_tensors(self, k: int) -> dict[str, Tensor]:
        """Member k's form tensors: its buffers, and its slices of the stacked parameters."""
        head = self.heads[k]
        own = {n: self.params[_FORMS + n][k] for n, _ in head.named_parameters()}
        return {**dict(head.named_buffers()), **own}

    def zero_missing_grads(self) -> None:
        """A zero gradient for the form parameters where a step left them none (as
        :meth:`FormTraining.zero_missing_grads` does for ``train_model``)."""
        for n, p in self.params.items():
            if n.startswith(_FORMS) and p.grad is None:
                p.grad = torch.zeros_like(p)

    @torch.no_grad()
    def step(self, active: np.ndarray, config: TrainConfig, lr: float) -> None:
        """Clipping, then one Adam step, for the members in ``active`` only."""
        every = len(active) == len(self.models)
        index = slice(None) if every else torch.from_numpy(active)
        grads = {n: p.grad for n, p in self.params.items() if p.grad is not None}
        if config.grad_clip is not None:
            squares = sum(g[index].reshape(len(active), -1).pow(2).sum(1) for g in grads.values())
            assert isinstance(squares, Tensor)
            coef = (config.grad_clip / (squares.sqrt() + 1e-6)).clamp(max=1.0)
        self.steps[active] += 1
        t = torch.from_numpy(self.steps[active]).to(torch.float64)
        beta1, beta2 = _BETAS
        step_size = (lr / (1 - beta1**t)).to(torch.float32)
        bias2_sqrt = (1 - beta2**t).sqrt().to(torch.float32)
        for n, p in self.params.items():
            g = grads.get(n)
            if g is None:
                continue
            shape = (len(active),) + (1,) * (p.dim() - 1)
            if every:  # in place: no gathering, no scattering
                grad, m, v, param = g, self.exp_avg[n], self.exp_avg_sq[n], p
            else:
                grad, m, v, param = (
                    g[index],
                    self.exp_avg[n][index],
                    self.exp_avg_sq[n][index],
                    p[index],
                )
            if config.grad_clip is not None:
                grad = grad.mul_(coef.view(shape))
            if config.weight_decay and not n.startswith(_FORMS):
                grad = grad.add(param, alpha=config.weight_decay)
            m.mul_(beta1).add_(grad, alpha=1 - beta1)
            v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            denom = (v.sqrt() / bias2_sqrt.view(shape)).add_(_EPS)
            param.addcdiv_(m * step_size.view(shape), denom, value=-1.0)
            if not every:
                self.exp_avg[n][index], self.exp_avg_sq[n][index], p[index] = m, v, param
        for p in self.params.values():
            p.grad = None


class _Forward:
    """The stacked forward pass of the members in ``active`` on their own padded batches."""

    def __init__(self, stack: _Stack) -> None:
        self.stack = stack
        first = stack.models[0]
        self.model = first
        self.encoder = _layers(first.encoder)
        self.head = _layers(first.head)
        self.hidden = first.hidden_size
        self._lstms: dict[tuple[int, bool], nn.LSTM] = {}
        self._identities: dict[int, dict[str, Tensor]] = {}

    def _lstm(self, k: int, *, projected: bool = False) -> nn.LSTM:
        """An LSTM module for ``functional_call`` with k members' units: its input is the
        embedding (k = 1) or, ``projected``, the members' input products (4·k·H wide)."""
        key = (k, projected)
        if key not in self._lstms:
            width = 4 * self.hidden * k if projected else self.model.config.encoder[-1] * k
            self._lstms[key] = nn.LSTM(width, self.hidden * k, batch_first=True)
        return self._lstms[key]

    def _identity_weights(self, n: int) -> dict[str, Tensor]:
        """The projected joint LSTM's input weights: the identity (n × n), biases zero."""
        if n not in self._identities:
            zeros = torch.zeros(n)
            self._identities[n] = {"weight_ih_l0": torch.eye(n), "bias_ih_l0": zeros,
                                   "bias_hh_l0": zeros}  # fmt: skip
        return self._identities[n]

    def _linear(self, z: Tensor, prefix: str, name: str, index: Tensor | slice) -> Tensor:
        w = self.stack.params[f"{prefix}.{name}.weight"][index]  # K,out,in
        b = self.stack.params[f"{prefix}.{name}.bias"][index]  # K,out
        return torch.baddbmm(b[:, None, :], z, w.transpose(1, 2))  # K,N,out

    @staticmethod
    def _relu_dropout(
        z: Tensor, layer: FastDropout, gens: list[torch.Generator], shapes: list[tuple[int, int]]
    ) -> Tensor:
        """``relu(z)``, then each member's dropout mask as :class:`FastDropout` would draw it on
        its own batch (B_k, T_k, W) from its own generator, laid into the padded (B, T) grid
        (padding dropped): one pass (:func:`spectator.models.relu_dropout.relu_dropout`)."""
        K, _, W = z.shape
        B = max(b for b, _ in shapes)
        T = z.shape[1] // B
        draws = np.zeros((K, B, T, W), np.uint8)
        for k, (gen, (b, t)) in enumerate(zip(gens, shapes, strict=True)):
            seed = int(torch.randint(0, 2**62, (1,), generator=gen))
            draws[k, :b, :t] = layer.draws(seed, (b, t, W))
        return relu_dropout(z, draws, layer._threshold, layer.scale)

    def _run_lstm(self, e: Tensor, index: Tensor | slice, B: int, T: int) -> Tensor:  # noqa: N803
        """h (K, B·T, H) of every member's LSTM on its embeddings e (K, B·T, E)."""
        K, _, E = e.shape
        H = self.hidden
        p = self.stack.params
        w_ih, w_hh = p["lstm.weight_ih_l0"][index], p["lstm.weight_hh_l0"][index]
        b_ih, b_hh = p["lstm.bias_ih_l0"][index], p["lstm.bias_hh_l0"][index]
        h0, c0 = p["h0"][index], p["c0"][index]  # K,H
        if K <= KERNEL_MAX_MEMBERS and torch.is_grad_enabled() and lstm_kernel.applies(e, w_hh):
            # The compiled recurrence (as train_model's forward runs it), each member's LSTM
            # on its own input products: one batched product for them all.
            x = torch.baddbmm((b_ih + b_hh)[:, None, :], e, w_ih.transpose(1, 2))  # K,B·T,4H
            h = lstm_kernel.lstm_recurrence(x.view(K, B, T, 4 * H), w_hh, h0, c0)
            return h.view(K, B * T, H)
        if K * H > BLOCK_DIAGONAL_MAX:
            outs = []
            for k in range(K):
                weights = {"weight_ih_l0": w_ih[k], "weight_hh_l0": w_hh[k],
                           "bias_ih_l0": b_ih[k], "bias_hh_l0": b_hh[k]}  # fmt: skip
                state = (h0[k].expand(1, B, H).contiguous(), c0[k].expand(1, B, H).contiguous())
                out, _ = functional_call(self._lstm(1), weights, (e[k].view(B, T, E), state))
                outs.append(out.reshape(B * T, H))
            return torch.stack(outs)

        # The input product of every member as one batched product, in the joint LSTM's
        # gate-major order (gate, member, unit); the joint LSTM's own input weights are then
        # the identity, so its input product and the gradient of its input weights are
        # 4KH wide rather than KE (a quarter of the block-diagonal's cost at E = 32, H = 2).
        bias = (b_ih + b_hh)[:, None, :]  # K,1,4H
        x = torch.baddbmm(bias, e, w_ih.transpose(1, 2))  # K,B·T,4H
        x = x.view(K, B, T, 4, H).permute(1, 2, 3, 0, 4).reshape(B, T, 4 * K * H)
        blocks = [torch.block_diag(*w_hh[:, g * H : (g + 1) * H]) for g in range(4)]  # type: ignore[no-untyped-call]
        weights = {**self._identity_weights(4 * K * H), "weight_hh_l0": torch.cat(blocks)}
        state = (
            h0.reshape(1, 1, K * H).expand(1, B, K * H).contiguous(),
            c0.reshape(1, 1, K * H).expand(1, B, K * H).contiguous(),
        )
        joint: Tensor = functional_call(self._lstm(K, projected=True), weights, (x, state))[0]
        return joint.reshape(B, T, K, H).permute(2, 0, 1, 3).reshape(K, B * T, H)

    def returns(
        self,
        members: np.ndarray,
        batches: list[tuple[Tensor, Tensor]],
        gens: list[torch.Generator] | None,
    ) -> Tensor:
        """Predicted returns (K, B) of each member on its batch (x (B_k, T_k, D), lengths)."""
        # Every member (in order): their stacked weights as they are, not gathered (a copy
        # forward, a scatter backward).
        every = len(members) == len(self.stack.models)
        index: Tensor | slice = slice(None) if every else torch.from_numpy(members)
        shapes = [(int(x.shape[0]), int(x.shape[1])) for x, _ in batches]
        B, T = max(b for b, _ in shapes), max(t for _, t in shapes)
        D = self.model.config.obs_dim
        x = torch.zeros(len(batches), B, T, D)
        lengths = torch.zeros(len(batches), B, dtype=torch.long)
        for k, (m, (xk, lk)) in enumerate(zip(members.tolist(), batches, strict=True)):
            x[k, : xk.shape[0], : xk.shape[1]] = self.stack.models[m].normaliser(xk)
            lengths[k, : xk.shape[0]] = lk
        z = x.view(len(batches), B * T, D)
        for name, dropout in self.encoder:
            z = self._linear(z, "encoder", name, index)
            if dropout is not None and gens is not None and dropout._threshold:
                z = self._relu_dropout(z, dropout, gens, shapes)
            else:
                z = F.relu(z)
        e = z
        if self.model.uses_lstm:
            h = self._run_lstm(e, index, B, T)
        else:
            h = e.new_zeros(len(batches), B * T, 0)
        z = self.model.head_input(e, h)
        last = len(self.head) - 1
        for i, (name, dropout) in enumerate(self.head):
            z = self._linear(z, "head", name, index)
            if i < last:
                if dropout is not None and gens is not None and dropout._threshold:
                    z = self._relu_dropout(z, dropout, gens, shapes)
                else:
                    z = F.relu(z)
        out = self.model._output(z).view(len(batches), B, T)
        mask = torch.arange(T)[None, None, :] < lengths[..., None]
        if self.model.cumulative:
            last_step = (lengths - 1).clamp(min=0)
            return out.gather(2, last_step[..., None]).squeeze(2) * (lengths > 0)
        return (out * mask).sum(2)


def _check(models: Sequence[MILRewardModel], configs: Sequence[TrainConfig]) -> None:
    if not models or len(models) != len(configs):
        raise ValueError("need one TrainConfig per member, and at least one member")
    for name in _SHARED_FIELDS:
        values = {getattr(c, name) for c in configs}
        if len(values) > 1:
            raise ValueError(f"members must share {name}; got {sorted(map(str, values))}")


def train_members(
    models: Sequence[MILRewardModel],
    trains: Sequence[Bags],
    vals: Sequence[Bags],
    configs: Sequence[TrainConfig],
    *,
    forms: Sequence[LabelForms | None] | None = None,
    on_epoch: Callable[[MemberEpoch], None] | None = None,
) -> list[TrainResult]:
    """Trains every member in place, together; each ends holding its best validation epoch.

    Args:
        models: the members, each built with its own initialisation and carrying its training
            split's normaliser and the task's label scale (as for ``train_model``).
        trains, vals: each member's training and validation bags (the same objects for a
            shared split).
        configs: each member's recipe; all fields but ``seed`` (and ``restarts``) must agree.
        forms: each member's preferences and ratings over its bags (as ``train_model``'s
            ``forms``); all or none of the members must have training labels of a kind.
        on_epoch: called after each epoch of each member still training.

    Returns:
        One :class:`TrainResult` per member; ``seconds`` is the wall time until that member
        stopped (the members' time is shared, so these overlap).
    """
    _check(models, configs)
    if not (len(trains) == len(vals) == len(models)):
        raise ValueError("need training and validation bags for every member")
    if forms is not None and len(forms) != len(models):
        raise ValueError("need the label forms of every member (None for one without)")
    config = configs[0]
    torch.set_num_threads(config.threads)
    K = len(models)
    rngs = [np.random.default_rng(c.seed) for c in configs]
    gens = [torch.Generator().manual_seed(c.seed) for c in configs]
    if config.forget_bias is not None:
        for model in models:
            model.set_forget_bias(config.forget_bias)
    if config.encoder_active is not None:
        for model, train, rng in zip(models, trains, rngs, strict=True):
            sample = train.valid_steps()
            pick = rng.choice(len(sample), size=min(len(sample), 50_000), replace=False)
            calibrate_encoder(model, torch.from_numpy(sample[np.sort(pick)]), config.encoder_active)
    scales = torch.tensor([float(m.config.label_scale) for m in models])
    plans = [
        FormTraining.make(c, t, None if forms is None else forms[k], float(scales[k]))
        for k, (c, t) in enumerate(zip(configs, trains, strict=True))
    ]
    if len({p is None for p in plans}) > 1:
        raise ValueError("either every member or none has preferences or ratings to train on")
    for k in range(K):
        _check_labels(trains[k], vals[k], None if forms is None else forms[k], plans[k])
    deltas = [
        huber_delta(c, t, float(scales[k]))
        for c, t, k in zip(configs, trains, range(K), strict=True)
    ]
    # each member's own Huber threshold (every member or none has one: they share the recipe)
    thresholds = None if deltas[0] is None else torch.tensor([d or 0.0 for d in deltas])
    with_forms = [p for p in plans if p is not None]
    stack = _Stack(models, [p.head for p in with_forms] or None)
    forward = _Forward(stack)
    results = [TrainResult(-1, math.inf, 0, 0.0) for _ in range(K)]
    best = [stack.member_state(k) for k in range(K)]
    training = np.ones(K, bool)
    start = time.perf_counter()
    for epoch in range(config.max_epochs):
        if not training.any():
            break
        t0 = time.perf_counter()
        lr = _lr_at(config, epoch)
        members = np.flatnonzero(training)
        orders = {
            k: return_batches(trains[k], config.batch_size, rngs[k]) for k in members.tolist()
        }
        form_steps: dict[int, list[FormStep]] = {}
        for k in members.tolist():
            plan = plans[k]
            if plan is not None:
                form_steps[k] = plan.steps(len(orders[k]), config.batch_size)
        lengths_of = {k: len(form_steps.get(k, orders[k])) for k in members.tolist()}
        totals, counts = np.zeros(K), np.zeros(K)
        for i in range(max(lengths_of.values())):
            stepping = np.array([k for k in members if i < lengths_of[int(k)]], np.int64)
            losses: dict[int, Tensor] = {}
            sizes = dict.fromkeys(stepping.tolist(), 0)
            with_returns = np.array([k for k in stepping if i < len(orders[int(k)])], np.int64)
            if len(with_returns):
                batches, targets = [], []
                for k in with_returns.tolist():
                    x, lengths, y = trains[k].batch(orders[k][i])
                    batches.append((x, lengths))
                    targets.append(y)
                    sizes[k] += len(y)
                pred = forward.returns(with_returns, batches, [gens[k] for k in with_returns])
                y = torch.zeros_like(pred)
                valid = torch.zeros_like(pred, dtype=torch.bool)
                for j, yk in enumerate(targets):
                    y[j, : len(yk)] = yk
                    valid[j, : len(yk)] = True
                n = torch.tensor([len(t) for t in targets], dtype=torch.float32)
                err = (pred - y) / scales[torch.from_numpy(with_returns)][:, None]
                own = None if thresholds is None else thresholds[torch.from_numpy(with_returns)]
                err = return_error_loss(err, None if own is None else own[:, None])
                member_losses = (err * valid).sum(1) / n  # each member's mean over its own bags
                for j, k in enumerate(with_returns.tolist()):
                    losses[k] = member_losses[j]
            with_labels = np.array(
                [k for k in stepping if k in form_steps and len(form_steps[int(k)][i])], np.int64
            )
            if len(with_labels):
                steps = [form_steps[k][i] for k in with_labels.tolist()]
                batches = []
                for k, step in zip(with_labels.tolist(), steps, strict=True):
                    x, lengths, _ = trains[k].batch(step.bags)
                    batches.append((x, lengths))
                pred = forward.returns(with_labels, batches, [gens[k] for k in with_labels])
                for j, (k, step) in enumerate(zip(with_labels.tolist(), steps, strict=True)):
                    plan = plans[k]
                    assert plan is not None
                    scaled = pred[j, : len(step.bags)] / scales[k]
                    term = plan.step_loss(scaled, step, stack.head_tensors(k))
                    assert term is not None
                    losses[k] = term if k not in losses else losses[k] + term
                    sizes[k] += len(step)
            total = torch.stack([losses[k] for k in stepping.tolist()]).sum()
            total.backward()  # type: ignore[no-untyped-call]
            if with_forms:
                stack.zero_missing_grads()
            stack.step(stepping, config, lr)
            for k in stepping.tolist():
                totals[k] += float(losses[k].detach()) * sizes[k]
                counts[k] += sizes[k]
        seconds = time.perf_counter() - t0
        for k in members.tolist():
            stack.write_back(k)
            val_mse, val_return = val_return_loss(models[k], vals[k], deltas[k])
            plan = plans[k]
            val_loss = val_return if plan is None else plan.val_loss(models[k], vals[k], val_return)
            log = EpochLog(
                epoch, totals[k] / max(counts[k], 1), val_mse, seconds,
                math.nan if plan is None and deltas[k] is None else val_loss,
            )  # fmt: skip
            result = results[k]
            result.history.append(log)
            result.epochs_run = epoch + 1
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_val_return_mse = val_loss, val_mse
                result.best_epoch = epoch
                best[k] = stack.member_state(k)
            if on_epoch is not None:
                on_epoch(MemberEpoch(k, log, result))
            if not math.isfinite(log.train_loss) or epoch - result.best_epoch >= config.patience:
                training[k] = False
                result.seconds = time.perf_counter() - start
    elapsed = time.perf_counter() - start
    for k, model in enumerate(models):
        with torch.no_grad():
            for name, param in model.named_parameters():
                param.copy_(best[k][name])
            plan = plans[k]
            if plan is not None:
                for name, param in plan.head.named_parameters():
                    param.copy_(best[k][_FORMS + name])
                results[k].label_forms = plan.state(model, trains[k])
        model.eval()
        if training[k]:
            results[k].seconds = elapsed
    return results


def member_configs(recipe: TrainConfig, seeds: Sequence[int]) -> list[TrainConfig]:
    """``recipe`` once per member, with each member's seed."""
    return [replace(recipe, seed=int(s)) for s in seeds]
