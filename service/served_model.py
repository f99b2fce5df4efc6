"""One servable model version: :class:`ServedModel`, and model-name parsing.

A :class:`ServedModel` holds a loaded checkpoint twice over: the torch module for whole
trajectories (``/v1/rewards``, one padded forward) and a
:class:`spectator.models.NumpyStepper` for streaming, because for the one-to-64 sessions a
request steps, numpy's call is cheaper than torch's (docs/benchmarks.md, "Model step";
``benchmarks/model_step.py``). Both compute the same maths, so a streamed episode equals its
scored trajectory to float32 rounding (tested).

An ensemble checkpoint (:class:`spectator.models.EnsembleRewardModel`, K members) is served
the same way, its reward the members' mean; :attr:`ServedModel.ensemble` is set and the
``*_with_std`` paths (the stepper's ``step_with_std``, the model's ``predict_with_std``)
add the members' std of each reward (and of each return, scoring). A single model's paths
are the ones it always had: only an ensemble pays for the std (one more reduction a step).

It also turns JSON observations into a float32 array (n, D), with errors that say which
observation is wrong and what the model observes, and refuses the answers of an observation
the model cannot score: finite float32 inputs as large as 3e38 overflow the maths to ±inf
or NaN, which JSON cannot carry (they would leave as ``null``) and which would poison a
session's state for every later step.

Names are ``<task>-<arch>`` (``key-csc``); ``name@version`` pins a version. Names are
checked against :data:`NAME_PATTERN` before any lookup; they never become paths.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from numpy.typing import NDArray

from spectator.models import (
    Checkpoint,
    EnsembleNumpyStepper,
    EnsemblePrediction,
    EnsembleRewardModel,
    MILRewardModel,
    NumpyStepper,
    Prediction,
)
from spectator.service.offload import CHUNK_ROWS, pace
from spectator.service.problem import ProblemError

__all__ = ["F32", "NAME_PATTERN", "ServedModel", "parse_model_ref"]

F32 = NDArray[np.float32]
NAME_PATTERN = re.compile(r"[a-z0-9][a-z0-9_\-]{0,78}-(isnn|emb|ins|csc)")
_REF = re.compile(r"(?P<name>[^@]{1,200})(?:@(?P<version>[^@]{1,20}))?")
_ASCII_DIGITS = re.compile(r"[0-9]+")  # not \d, which matches every script's digits
_P = TypeVar("_P", Prediction, EnsemblePrediction)
#: A number below this magnitude rounds to a finite float32: FLT_MAX and half its ulp
#: (2^128 - 2^103), where round-to-nearest-even gives inf.
_F32_LIMIT = 2.0**128 - 2.0**103
#: Rows a request checks in Python first (:meth:`ServedModel._plainly_valid`).
_SMALL_ROWS = 4


def parse_model_ref(ref: str, version: int | None = None) -> tuple[str, int | None]:
    """``"key-csc@2"`` → ``("key-csc", 2)``; ``version`` (from a body field) must agree."""
    match = _REF.fullmatch(ref)
    if match is None or not NAME_PATTERN.fullmatch(match["name"]):
        shown = ref if len(ref) <= 80 else ref[:77] + "..."
        raise ProblemError(
            "invalid-model-name",
            f"{shown!r} is not a model name: names are <task>-<arch> in lower case (letters, "
            "digits, '_' and '-'), arch one of isnn, emb, ins, csc, optionally @<version> "
            "(e.g. key-csc or key-csc@2); GET /v1/models lists them",
        )
    pinned: int | None = None
    if match["version"] is not None:
        # ASCII digits only: str.isdigit() also takes '²' and '①' (which int() refuses:
        # a 500) and '٢' or '２' (which int() reads as 2).
        if not _ASCII_DIGITS.fullmatch(match["version"]) or int(match["version"]) < 1:
            raise ProblemError(
                "invalid-model-name",
                f"{ref!r}: the version after '@' must be a positive integer (ASCII digits 0-9)",
            )
        pinned = int(match["version"])
    if version is not None and pinned is not None and version != pinned:
        raise ProblemError(
            "invalid-request",
            f"the model {ref!r} pins version {pinned} but the body asks for version {version}; "
            "give the version once",
        )
    return match["name"], pinned if pinned is not None else version


@dataclass(frozen=True, eq=False)
class ServedModel:
    """A loaded model version, ready to stream and score.

    ``members`` is K for an ensemble checkpoint and 1 for a single model; ``ensemble`` says
    which it is (a one-member ensemble is still one: its answers carry a std, 0)."""

    checkpoint: Checkpoint
    stepper: NumpyStepper = field(repr=False)
    h0: F32 = field(repr=False)
    c0: F32 = field(repr=False)
    members: int = 1
    ensemble: bool = False

    @classmethod
    def from_checkpoint(cls, checkpoint: Checkpoint) -> ServedModel:
        stepper = NumpyStepper.from_model(checkpoint.model)
        h, c, _ = stepper.initial_state(1)
        model = checkpoint.model
        ensemble = isinstance(model, EnsembleRewardModel)
        members = len(model.members) if isinstance(model, EnsembleRewardModel) else 1
        return cls(checkpoint, stepper, h[0].copy(), c[0].copy(), members, ensemble)

    # -- identity ----------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.checkpoint.name

    @property
    def version(self) -> int:
        return self.checkpoint.version

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    @property
    def path(self) -> Path:
        return self.checkpoint.path

    @property
    def content_hash(self) -> str:
        return str(self.checkpoint.metadata.get("content_hash", ""))

    @property
    def model(self) -> MILRewardModel:
        return self.checkpoint.model

    @property
    def obs_dim(self) -> int:
        return self.model.config.obs_dim

    @property
    def obs_names(self) -> tuple[str, ...]:
        return self.model.config.obs_names

    @property
    def hidden_size(self) -> int:
        return self.model.hidden_size

    def info(self) -> dict[str, Any]:
        """What ``GET /v1/models/{name}`` says about this version."""
        meta = self.checkpoint.metadata
        cfg = self.model.config
        return {
            "version": self.version,
            "task": meta.get("task"),
            "arch": cfg.arch,
            "preset": cfg.preset,
            "obs_dim": cfg.obs_dim,
            "obs_names": list(cfg.obs_names),
            "hidden_size": self.hidden_size,
            "members": self.members,
            "h0": self.h0.tolist(),
            "c0": self.c0.tolist(),
            "label_scale": cfg.label_scale,
            "normaliser": cfg.normaliser.kind,
            "parameters": meta.get("parameters"),
            "metrics": meta.get("metrics", {}),
            "seed": meta.get("seed"),
            "created_at": meta.get("created_at"),
            "content_hash": self.content_hash,
        }

    # -- inputs ------------------------------------------------------------------------------
    def observations(self, rows: Sequence[Sequence[float]], where: str = "observations") -> F32:
        """JSON rows → float32 (n, D), or a 422 naming the first bad row ``where[i]``."""
        return self._checked(rows, lambda i: f"{where}[{i}]")

    def observation(self, row: Sequence[float], where: str) -> F32:
        """One JSON row → float32 (1, D); errors name it ``where``."""
        return self._checked([row], lambda _: where)

    def _checked(self, rows: Sequence[Sequence[float]], name: Callable[[int], str]) -> F32:
        if len(rows) <= _SMALL_ROWS and self._plainly_valid(rows):
            return np.asarray(rows, dtype=np.float32)  # nothing to report: no errstate
        if len(rows) <= CHUNK_ROWS:
            return self._checked_chunk(rows, name, 0)
        # In chunks of rows, so that a large request's thread can hand the GIL back to the
        # event loop between them (spectator.service.offload); the same errors, in the same
        # order: the first row of a wrong length anywhere, then the first value not finite.
        chunks = [rows[i : i + CHUNK_ROWS] for i in range(0, len(rows), CHUNK_ROWS)]
        arrays = [self._converted(c, name, k * CHUNK_ROWS) for k, c in enumerate(chunks)]
        for k, (chunk, x) in enumerate(zip(chunks, arrays, strict=True)):
            self._finite(chunk, x, name, k * CHUNK_ROWS)
        return np.concatenate(arrays)

    def _plainly_valid(self, rows: Sequence[Sequence[float]]) -> bool:
        """Whether a few rows are all of the model's length and every value converts to a
        finite float32, checked in Python (for a step's row or two, cheaper than numpy's
        errstate and isfinite); False leaves them to the checks that say what is wrong."""
        dim = self.obs_dim
        try:
            return all(len(row) == dim for row in rows) and all(
                -_F32_LIMIT < v < _F32_LIMIT for row in rows for v in row
            )
        except TypeError:
            return False

    def _checked_chunk(
        self, rows: Sequence[Sequence[float]], name: Callable[[int], str], start: int
    ) -> F32:
        x = self._converted(rows, name, start)
        self._finite(rows, x, name, start)
        return x

    def _converted(
        self, rows: Sequence[Sequence[float]], name: Callable[[int], str], start: int
    ) -> F32:
        pace()
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # reported below, with a reason
                x = np.asarray(rows, dtype=np.float32)
        except (ValueError, TypeError):
            x = np.empty((0, 0), np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            for i, row in enumerate(rows):
                if len(row) != self.obs_dim:
                    raise self._length_error(name(start + i), len(row))
            raise self._length_error(name(start), x.shape[-1] if x.ndim else 0)
        return x

    def _finite(
        self, rows: Sequence[Sequence[float]], x: F32, name: Callable[[int], str], start: int
    ) -> None:
        finite = np.isfinite(x)
        if not finite.all():
            i, j = (int(k) for k in np.argwhere(~finite)[0])
            raise ProblemError(
                "observation-not-finite",
                f"{name(start + i)}[{j}] ({self.obs_names[j]}) is {rows[i][j]!r}, which is not a "
                "finite float32 (NaN, ±inf and magnitudes over 3.4e38 are refused): send the "
                "observation the environment produced",
                at=[start + i, j],
            )

    def _length_error(self, where: str, got: int) -> ProblemError:
        names = ", ".join(self.obs_names)
        return ProblemError(
            "observation-length",
            f"{where}: expected an observation of length {self.obs_dim}, got {got}: "
            f"{self.ref} observes [{names}]",
            expected=self.obs_dim,
            got=got,
        )

    def out_of_range(self, where: str) -> ProblemError:
        """The 422 for an observation whose reward or state is not finite."""
        return ProblemError(
            "observation-out-of-range",
            f"{where}: {self.ref} computes a reward or hidden state that is not finite for "
            "this observation (its values are far outside anything the model was trained "
            "on); send the observation the environment produced, scaled as in training. "
            "The session did not advance",
        )

    @staticmethod
    def all_finite(*arrays: NDArray[np.float32]) -> bool:
        """Whether every value is finite (the per-step check: a few µs)."""
        return all(bool(np.isfinite(a).all()) for a in arrays)

    @staticmethod
    def finite_rows(*arrays: NDArray[np.float32]) -> NDArray[np.bool_]:
        """(n,) True where row k of every array (n, …) is finite."""
        n = arrays[0].shape[0]
        ok = np.ones(n, bool)
        for a in arrays:
            if a.size:  # (n, 0) hidden states of hidden-size-0 models have nothing to check
                ok &= np.isfinite(a.reshape(n, -1)).all(axis=1)
        return ok

    # -- maths ------------------------------------------------------------------------------
    def step(self, x: F32, h: F32, c: F32, prev: F32) -> tuple[F32, F32, F32, F32]:
        """B sessions, one step: x (B, D), h/c (B, H), prev (B,) → rewards (B,) and the state."""
        return self.stepper.step(x, h, c, prev)

    def step_with_std(
        self, x: F32, h: F32, c: F32, prev: F32
    ) -> tuple[F32, F32 | None, F32, F32, F32]:
        """:meth:`step`, and for an ensemble the members' std of each reward (B,): rewards,
        reward_std (None for a single model), h, c, prev."""
        if self.ensemble:
            assert isinstance(self.stepper, EnsembleNumpyStepper)
            return self.stepper.step_with_std(x, h, c, prev)
        r, h, c, prev = self.stepper.step(x, h, c, prev)
        return r, None, h, c, prev

    def step_many(
        self, x: F32, h: F32, c: F32, prev: F32
    ) -> tuple[F32, F32 | None, F32, F32, F32, F32]:
        """One session, n consecutive steps: x (n, D) → rewards (n,), reward_std (n,) (an
        ensemble's; None for a single model), hidden (n, H), h, c, prev."""
        if self.ensemble:
            return self._step_many_with_std(x, h, c, prev)
        n = x.shape[0]
        rewards = np.empty(n, np.float32)
        hidden = np.empty((n, self.hidden_size), np.float32)
        for i in range(n):
            pace()  # in the large-request thread: the event loop's turn, now and then
            r, h, c, prev = self.stepper.step(x[i : i + 1], h, c, prev)  # 1,D → 1
            rewards[i] = r[0]
            hidden[i] = h[0]
        return rewards, None, hidden, h, c, prev

    def _step_many_with_std(
        self, x: F32, h: F32, c: F32, prev: F32
    ) -> tuple[F32, F32, F32, F32, F32, F32]:
        stepper = self.stepper
        assert isinstance(stepper, EnsembleNumpyStepper)
        n = x.shape[0]
        rewards = np.empty(n, np.float32)
        std = np.empty(n, np.float32)
        hidden = np.empty((n, self.hidden_size), np.float32)
        for i in range(n):
            pace()
            r, s, h, c, prev = stepper.step_with_std(x[i : i + 1], h, c, prev)
            rewards[i] = r[0]
            std[i] = s[0]
            hidden[i] = h[0]
        return rewards, std, hidden, h, c, prev

    def score(
        self, trajectories: Sequence[F32], padded_cells: int = 65_536
    ) -> list[Prediction] | list[EnsemblePrediction]:
        """Whole trajectories (T_i, D) → one :class:`spectator.models.Prediction` each (an
        :class:`spectator.models.EnsemblePrediction`, with ``return_std`` and ``reward_std``,
        for an ensemble).

        Trajectories are sorted by length and forwarded in padded batches of at most
        ``padded_cells`` (bags × longest length), so one long trajectory among many short
        ones cannot blow the padding up to (count × longest).
        """
        model = self.model
        if isinstance(model, EnsembleRewardModel):
            return self._in_chunks(trajectories, padded_cells, model.predict_with_std)
        return self._in_chunks(trajectories, padded_cells, model.predict)

    @staticmethod
    def _in_chunks(
        trajectories: Sequence[F32],
        padded_cells: int,
        predict: Callable[[list[F32]], list[_P]],
    ) -> list[_P]:
        order = sorted(range(len(trajectories)), key=lambda i: len(trajectories[i]))
        out: list[_P | None] = [None] * len(order)
        start = 0
        while start < len(order):
            pace()
            stop = start + 1
            while (
                stop < len(order)
                and (stop + 1 - start) * max(len(trajectories[order[stop]]), 1) <= padded_cells
            ):
                stop += 1
            chunk = order[start:stop]
            for i, p in zip(chunk, predict([trajectories[i] for i in chunk]), strict=True):
                out[i] = p
            start = stop
        return [p for p in out if p is not None]

    def member_views(
        self, trajectories: Sequence[F32], padded_cells: int = 8192
    ) -> tuple[F32, F32]:
        """Every member's view of whole trajectories (T_i, D), for choosing what to label
        (``GET /v1/queries``): each member's predicted return, (N, K), and the mean over each
        trajectory's steps of each member's hidden state, (N, K·H), member k in columns
        k·H … (k+1)·H − 1 as in ``hidden`` (K = 1 for a single model).

        The std over the K columns of the returns (ddof 1) is what :meth:`score` answers as
        ``return_std``. Trajectories are forwarded sorted by length in padded batches of at
        most ``padded_cells`` cells (smaller batches than :meth:`score`'s: for five nav2d-size
        CSC members on one thread, 2,000 episodes of 100 steps took 0.55-0.7 s in batches of
        8,192 cells, 0.85-0.95 s in batches of 65,536), with :func:`pace` between members.
        """
        model = self.model
        members = list(model.members) if isinstance(model, EnsembleRewardModel) else [model]
        hidden_size = self.hidden_size // len(members)
        n = len(trajectories)
        returns = np.zeros((n, len(members)), np.float32)
        hidden = np.zeros((n, len(members) * hidden_size), np.float32)
        order = sorted(range(n), key=lambda i: len(trajectories[i]))
        start = 0
        while start < n:
            stop = start + 1
            while (
                stop < n
                and (stop + 1 - start) * max(len(trajectories[order[stop]]), 1) <= padded_cells
            ):
                stop += 1
            chunk = order[start:stop]
            longest = max(len(trajectories[chunk[-1]]), 1)  # sorted by length
            padded = np.zeros((len(chunk), longest, self.obs_dim), np.float32)
            lengths = np.zeros(len(chunk), np.int64)
            for row, i in enumerate(chunk):
                padded[row, : len(trajectories[i])] = trajectories[i]
                lengths[row] = len(trajectories[i])
            x, steps = torch.from_numpy(padded), torch.from_numpy(lengths)
            divisor = np.maximum(lengths, 1).astype(np.float32)[:, None]
            for k, member in enumerate(members):
                pace()
                with torch.inference_mode():  # served checkpoints are in eval mode
                    out = member(x, steps)
                returns[chunk, k] = out.returns.numpy()
                if hidden_size:
                    mean = out.hidden.sum(1).numpy() / divisor  # padding's hidden is zero
                    hidden[chunk, k * hidden_size : (k + 1) * hidden_size] = mean
            start = stop
        return returns, hidden
