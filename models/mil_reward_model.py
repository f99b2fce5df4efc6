"""The shared body of the four MIL reward models: encoder → (LSTM) → head.

Holds :class:`MILRewardModel` (the base class), :class:`MILOutput`, :class:`StepState` and
:class:`Prediction`. Subclasses choose what the head sees and how its outputs become
per-step rewards; everything else (normalisation, learnt initial state, padding, the label
scale, the output activation, streaming and numpy prediction) lives here once.

Timing: ``h_t`` is the LSTM state after consuming ``s_t``; the reward for ``s_t`` is computed
from it. ``step`` and ``forward`` run the same operations in the same order, the output
activation included, so streaming equals the full-bag forward to float32 rounding.

Shapes: B bags (episodes), T steps, D observation features, E encoder width, H hidden size.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from itertools import pairwise
from typing import Any, ClassVar, NamedTuple, cast

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from spectator.models import lstm_kernel
from spectator.models.config import Architecture, ModelConfig
from spectator.models.normaliser import InputNormaliser
from spectator.models.relu_dropout import relu_dropout, scaled_mask

__all__ = ["FORGET_BIAS", "MILOutput", "MILRewardModel", "Prediction", "StepState"]

#: The LSTM's forget-gate bias at build (a recipe may start training from another:
#: ``TrainConfig.forget_bias``).
FORGET_BIAS = 1.0


class MILOutput(NamedTuple):
    """``forward``'s result, in the task's units: returns (B,), rewards (B, T), hidden (B, T, H).

    Rewards and hidden states past each bag's length are zero.
    """

    returns: Tensor
    rewards: Tensor
    hidden: Tensor


class StepState(NamedTuple):
    """Per-session streaming state: h (B, H), c (B, H) and, for the Embedding Space LSTM, the
    previous cumulative prediction ``prev`` (B,) (zero elsewhere). Five floats a session."""

    h: Tensor
    c: Tensor
    prev: Tensor


class Prediction(NamedTuple):
    """numpy counterpart of :class:`MILOutput`."""

    returns: NDArray[np.float32]
    rewards: NDArray[np.float32]
    hidden: NDArray[np.float32]


class FastDropout(nn.Module):
    """Inverted dropout whose mask comes from numpy's PCG64 rather than torch's CPU RNG.

    The mask keeps a unit when a uniform 8-bit draw (the raw PCG64 stream's bytes) is at or
    above ``round(p · 256)``: the drop rate is ``p`` rounded to a multiple of 1/256
    (:attr:`rate`; 0.1 drops 26/256 = 0.1016), and the kept units are scaled by
    ``1 / (1 − rate)``, so the layer's mean is unchanged. Measured (one core, ten
    3,200 × 64 activations, forward and backward): 4.3 ms against 26 ms for 16-bit draws
    from ``Generator.bytes`` made into a torch mask; dropout was half of an Instance
    Space NN epoch, and most of a batched members' epoch. Each call seeds its generator from
    torch's RNG, so ``torch.manual_seed`` alone makes training reproducible, as with
    ``nn.Dropout``.
    """

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {p}")
        self.p = p
        self._threshold = min(round(p * 256), 255)
        #: The drop rate the masks have: ``p`` rounded to a multiple of 1/256.
        self.rate = self._threshold / 256
        self.scale = 1.0 / (1.0 - self.rate)

    @staticmethod
    def draws(seed: int, shape: tuple[int, ...]) -> np.ndarray:
        """The uint8 draws (``shape``) a mask drawn from ``seed`` compares to the threshold."""
        n = math.prod(shape)
        return np.random.PCG64(seed).random_raw((n + 7) // 8).view(np.uint8)[:n].reshape(shape)

    def mask(self, seed: int, shape: tuple[int, ...], out: np.ndarray | None = None) -> np.ndarray:
        """The mask (float32, ``shape``: 0 where dropped, :attr:`scale` where kept) drawn from
        ``seed``, written into ``out`` (a float32 view of that shape) if given."""
        return scaled_mask(self.draws(seed, shape), self._threshold, self.scale, out)

    @property
    def active(self) -> bool:
        """Whether the layer drops anything now (training, and a rate above 0)."""
        return self.training and self._threshold > 0

    def forward(self, x: Tensor) -> Tensor:
        if not self.active:
            return x
        seed = int(torch.randint(0, 2**62, (1,)))
        return x * torch.from_numpy(self.mask(seed, tuple(x.shape)))

    def after_relu(self, z: Tensor) -> Tensor:
        """``self(relu(z))`` (the same seed drawn, the same mask) as one pass
        (:func:`~spectator.models.relu_dropout.relu_dropout`)."""
        if not self.active:
            return F.relu(z)
        seed = int(torch.randint(0, 2**62, (1,)))
        return relu_dropout(z, self.draws(seed, tuple(z.shape)), self._threshold, self.scale)

    def extra_repr(self) -> str:
        return f"p={self.p}"


class _MLP(nn.Sequential):
    """An ``nn.Sequential`` of Linear, ReLU and :class:`FastDropout` layers that runs each
    ReLU with the dropout after it as one pass (:meth:`FastDropout.after_relu`); the same
    modules, names and state as the plain ``Sequential``."""

    def forward(self, x: Tensor) -> Tensor:
        modules = list(self)
        i = 0
        while i < len(modules):
            module = modules[i]
            after = modules[i + 1] if i + 1 < len(modules) else None
            if isinstance(module, nn.ReLU) and isinstance(after, FastDropout):
                x = after.after_relu(x)
                i += 2
            else:
                x = module(x)
                i += 1
        return x


def _mlp(sizes: Sequence[int], dropout: float, *, last_linear: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(pairwise(sizes)):
        layers.append(nn.Linear(n_in, n_out))
        if last_linear and i == len(sizes) - 2:
            break
        layers.append(nn.ReLU())
        if dropout > 0:
            layers.append(FastDropout(dropout))
    return _MLP(*layers)


class MILRewardModel(nn.Module):
    """Base class: build with a :class:`ModelConfig`, or use ``build_model``.

    Example:
        >>> from spectator.models import ModelConfig, build_model
        >>> model = build_model(ModelConfig.from_preset("csc", "nav2d"))
        >>> out = model(torch.zeros(4, 100, 2), torch.full((4,), 100))
        >>> out.rewards.shape, out.hidden.shape
        (torch.Size([4, 100]), torch.Size([4, 100, 2]))
    """

    arch: ClassVar[Architecture]
    uses_lstm: ClassVar[bool] = True
    # The Embedding Space LSTM's head predicts the return so far, C_t; rewards are its differences.
    cumulative: ClassVar[bool] = False

    label_scale: Tensor
    lstm: nn.LSTM
    h0: nn.Parameter
    c0: nn.Parameter

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.arch != self.arch:
            raise ValueError(f"{type(self).__name__} needs arch {self.arch!r}, got {config.arch!r}")
        self.config = config
        self.normaliser = InputNormaliser(config.normaliser)
        self.encoder = _mlp((config.obs_dim, *config.encoder), config.dropout, last_linear=False)
        emb = config.encoder[-1]
        h = config.hidden_size
        if self.uses_lstm:
            self.lstm = nn.LSTM(emb, h, batch_first=True)
            # Forget-gate bias 1 (Jozefowicz et al., 2015): the cell starts out keeping
            # its memory. With torch's default (±0.7 at random) some Timer seeds sat on
            # the predict-the-mean plateau for 60 epochs; with it they learnt to count.
            self.set_forget_bias(FORGET_BIAS)
            # Learnt initial state, zero-initialised.
            self.h0 = nn.Parameter(torch.zeros(h))
            self.c0 = nn.Parameter(torch.zeros(h))
        self.head = _mlp(
            (self.head_input_size(emb, h), *config.head, 1), config.dropout, last_linear=True
        )
        self.register_buffer(
            "label_scale", torch.tensor(config.label_scale, dtype=torch.float32), persistent=False
        )
        self._encoder_linears = [m for m in self.encoder if isinstance(m, nn.Linear)]
        self._head_linears = [m for m in self.head if isinstance(m, nn.Linear)]

    # -- what differs between architectures -------------------------------------------------
    @classmethod
    def head_input_size(cls, embedding_size: int, hidden_size: int) -> int:
        raise NotImplementedError

    def head_input(self, e: Tensor, h: Tensor) -> Tensor:
        """What the head sees at each step, from the embedding e (…, E) and h (…, H)."""
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------
    def lstm_weights(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The LSTM's W_ih (4H, E), W_hh (4H, H), b_ih (4H,), b_hh (4H,); gates i, f, g, o."""
        lstm = self.lstm
        names = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")
        w_ih, w_hh, b_ih, b_hh = (cast(Tensor, getattr(lstm, n)) for n in names)
        return w_ih, w_hh, b_ih, b_hh

    def set_forget_bias(self, value: float) -> None:
        """Sets the LSTM's forget-gate bias to ``value`` (``bias_ih``'s forget rows; ``bias_hh``'s
        zeroed), as it starts training: a larger bias starts the cell out keeping its memory
        longer (σ(1) = 0.73 of it a step, σ(2) = 0.88). A model without an LSTM is left as is."""
        if not self.uses_lstm:
            return
        h = self.config.hidden_size
        _, _, b_ih, b_hh = self.lstm_weights()
        with torch.no_grad():
            b_ih[h : 2 * h].fill_(value)
            b_hh[h : 2 * h].zero_()

    @property
    def hidden_size(self) -> int:
        """Size of the hidden state an agent receives (0 for the Instance Space NN)."""
        return self.config.hidden_size if self.uses_lstm else 0

    def _output(self, head_out: Tensor) -> Tensor:
        if self.config.output_activation == "leaky_relu":
            head_out = F.leaky_relu(head_out, self.config.leaky_slope)
        return head_out.squeeze(-1) * self.label_scale

    def forward(self, x: Tensor, lengths: Tensor) -> MILOutput:
        """Whole bags: x (B, T, D) padded, lengths (B,) → returns, rewards, hidden."""
        B, T, D = x.shape
        if D != self.config.obs_dim:
            raise ValueError(self._dim_message(D))
        lengths = lengths.to(device=x.device, dtype=torch.long)
        e = self.encoder(self.normaliser(x))  # B,T,E
        # h: B,T,H; the LSTM is causal, so padding never reaches a valid step.
        h = self._recur(e) if self.uses_lstm else e.new_zeros(B, T, 0)
        out = self._output(self.head(self.head_input(e, h)))  # B,T
        mask = torch.arange(T, device=x.device)[None, :] < lengths[:, None]  # B,T
        if self.cumulative:
            previous = F.pad(out[:, :-1], (1, 0))  # C_{t-1}, with C_{-1} = 0
            rewards = (out - previous) * mask
            last = (lengths - 1).clamp(min=0)
            returns = out.gather(1, last[:, None]).squeeze(1) * (lengths > 0)
        else:
            rewards = out * mask
            returns = rewards.sum(1)
        return MILOutput(returns, rewards, h * mask[..., None])

    def _recur(self, e: Tensor) -> Tensor:
        """The LSTM's h (B, T, H) over the embeddings e (B, T, E): the compiled recurrence
        (:mod:`spectator.models.lstm_kernel`) while gradients are taken on the CPU (1.3 ms
        forward and backward for 32 bags of 100 steps against ``nn.LSTM``'s 1.9 ms, one
        thread); ``nn.LSTM`` otherwise."""
        B = e.shape[0]
        w_ih, w_hh, b_ih, b_hh = self.lstm_weights()
        if torch.is_grad_enabled() and lstm_kernel.applies(e, w_hh):
            xg = F.linear(e, w_ih, b_ih + b_hh)[None]  # 1,B,T,4H: one LSTM of the loop's K
            h = lstm_kernel.lstm_recurrence(xg, w_hh[None], self.h0[None], self.c0[None])
            return h[0]
        h0 = self.h0.expand(1, B, -1).contiguous()  # 1,B,H
        c0 = self.c0.expand(1, B, -1).contiguous()
        return cast(Tensor, self.lstm(e, (h0, c0))[0])

    def initial_state(self, batch_size: int) -> StepState:
        """The learnt (h0, c0) for ``batch_size`` sessions, and prev = 0."""
        p = next(self.parameters())
        H = self.hidden_size
        if self.uses_lstm:
            h = self.h0.detach().expand(batch_size, H).clone()
            c = self.c0.detach().expand(batch_size, H).clone()
        else:
            h = c = p.new_zeros(batch_size, 0)
        return StepState(h, c, p.new_zeros(batch_size))

    def step(self, x_t: Tensor, state: StepState) -> tuple[Tensor, StepState]:
        """One step of B sessions: x_t (B, D) → rewards (B,), the next state.

        Runs the layers as plain functions (no dropout: streaming is for inference), which
        keeps the per-call overhead close to a bare ``LSTMCell`` + ``Linear``.
        """
        if x_t.shape[-1] != self.config.obs_dim:
            raise ValueError(self._dim_message(x_t.shape[-1]))
        e = self.normaliser(x_t)
        for lin in self._encoder_linears:
            e = F.relu(F.linear(e, lin.weight, lin.bias))  # B,E
        if self.uses_lstm:
            h, c = torch.lstm_cell(e, (state.h, state.c), *self.lstm_weights())  # B,H each
        else:
            h, c = state.h, state.c
        z = self.head_input(e, h)
        last = len(self._head_linears) - 1
        for i, lin in enumerate(self._head_linears):
            z = F.linear(z, lin.weight, lin.bias)
            if i < last:
                z = F.relu(z)
        out = self._output(z)  # B
        if self.cumulative:
            return out - state.prev, StepState(h, c, out)
        return out, StepState(h, c, state.prev)

    # -- numpy helpers -----------------------------------------------------------------------
    @contextmanager
    def _inference(self) -> Iterator[None]:
        was_training = self.training
        self.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            self.train(was_training)

    def _padded(
        self, trajectories: Sequence[NDArray[Any]] | NDArray[Any]
    ) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Trajectories (T_i, D), checked, as one zero-padded batch (B, T, D) and lengths (B,)."""
        arrays = [np.asarray(t, dtype=np.float32) for t in trajectories]
        for a in arrays:
            if a.ndim != 2 or a.shape[1] != self.config.obs_dim:
                raise ValueError(self._dim_message(a.shape[-1] if a.ndim else 0))
        lengths = np.array([len(a) for a in arrays], dtype=np.int64)
        T = max(int(lengths.max()), 1)
        padded = np.zeros((len(arrays), T, self.config.obs_dim), np.float32)  # B,T,D
        for i, a in enumerate(arrays):
            padded[i, : len(a)] = a
        return padded, lengths

    def predict(self, trajectories: Sequence[NDArray[Any]] | NDArray[Any]) -> list[Prediction]:
        """Scores whole trajectories of any lengths, each (T_i, D); one ``Prediction`` each.

        Runs in eval mode under ``torch.inference_mode()``; inputs are padded into one batch.
        """
        if len(trajectories) == 0:
            return []
        padded, lengths = self._padded(trajectories)
        with self._inference():
            out = self(torch.from_numpy(padded), torch.from_numpy(lengths))
            returns, rewards, hidden = (t.numpy() for t in out)
        return [
            Prediction(returns[i], rewards[i, :n], hidden[i, :n])
            for i, n in enumerate(lengths.tolist())
        ]

    def predict_step(
        self, observations: NDArray[Any], state: StepState | None = None
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], StepState]:
        """One step for B sessions from numpy (B, D): rewards (B,), h (B, H), the next state.

        ``state=None`` starts B new sessions from the learnt initial state.
        """
        x = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        if x.ndim != 2:
            raise ValueError(f"expected observations of shape (B, D), got {tuple(x.shape)}")
        with self._inference():
            if state is None:
                state = self.initial_state(x.shape[0])
            rewards, state = self.step(x, state)
        return rewards.numpy(), state.h.numpy(), state

    def _dim_message(self, got: int) -> str:
        names = ", ".join(self.config.obs_names)
        return (
            f"expected observations of length {self.config.obs_dim}, got {got}: this model "
            f"observes [{names}]"
        )
