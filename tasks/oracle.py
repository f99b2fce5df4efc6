"""The interface every task's reward oracle implements: a small pure state machine.

Holds :class:`HiddenStateOracle` (abstract: ``initial_hidden``, ``step``, ``step_batch``,
with ``run`` and ``run_batch`` built on them) and :class:`OracleTrace` (hidden states and
rewards along a trajectory or a padded batch of them).

Timing (Early et al. 2022, appendix E.1, footnote 6): at step t the oracle first updates its
hidden state, ``h_{t+1} = δ(h_t, s_t)``, then pays ``R(s_t, h_{t+1})``; only then does the
environment move to ``s_{t+1}``. ``step`` returns exactly ``(h_{t+1}, R(s_t, h_{t+1}))``.

Every oracle has two forms of the same maths: ``step`` (one state, Python floats: the
reference a reader checks against the paper) and ``step_batch`` (B states at once, numpy:
what dataset generation uses). Tests hold them equal. Both read states as float64, so a
float32 observation gives the same answer in either form.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["HiddenStateOracle", "OracleTrace"]


@dataclass(frozen=True)
class OracleTrace:
    """An oracle run over one trajectory ``(T, …)`` or a padded batch ``(B, T, …)``.

    Attributes:
        hidden: ``h_{t+1}`` after consuming ``s_t``: ``(T, H)`` or ``(B, T, H)``; zero past
            a bag's length.
        rewards: ``R(s_t, h_{t+1})``: ``(T,)`` or ``(B, T)``; zero past a bag's length.
    """

    hidden: NDArray[np.float64]
    rewards: NDArray[np.float64]

    @property
    def returns(self) -> NDArray[np.float64]:
        """The sum of rewards over time: a scalar array for one trajectory, ``(B,)`` for a batch."""
        return np.asarray(self.rewards.sum(axis=-1), dtype=np.float64)


class HiddenStateOracle(ABC):
    """A non-Markovian reward function written as ``(hidden, state) -> (hidden', reward)``.

    Subclasses set the class attributes and implement :meth:`initial_hidden`, :meth:`step`
    and :meth:`step_batch`; nothing else is stored between calls, so one oracle object
    can score any number of trajectories, in any order.

    Attributes:
        name: the task name (``timer``, ``key``, …).
        obs_names: what each state feature means.
        hidden_names: what each hidden-state feature means.
        hidden_low: a lower bound on every reachable hidden state (per feature).
        hidden_high: an upper bound on every reachable hidden state (per feature).
    """

    name: ClassVar[str]
    obs_names: ClassVar[tuple[str, ...]]
    hidden_names: ClassVar[tuple[str, ...]]
    hidden_low: tuple[float, ...]
    hidden_high: tuple[float, ...]

    @property
    def obs_dim(self) -> int:
        """The length of a state vector."""
        return len(self.obs_names)

    @property
    def hidden_size(self) -> int:
        """The length of the hidden state."""
        return len(self.hidden_names)

    @abstractmethod
    def initial_hidden(self) -> NDArray[np.float64]:
        """``h_0``, shape ``(H,)``."""

    @abstractmethod
    def step(self, hidden: ArrayLike, state: ArrayLike) -> tuple[NDArray[np.float64], float]:
        """One step of the state machine: ``(h_t, s_t) -> (h_{t+1}, R(s_t, h_{t+1}))``."""

    @abstractmethod
    def step_batch(
        self, hidden: NDArray[np.float64], states: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`step` for B trajectories at once: hidden ``(B, H)``, states ``(B, D)``.

        Returns ``(B, H)`` new hidden states and ``(B,)`` rewards; inputs are not modified.
        """

    def initial_hidden_batch(self, batch: int) -> NDArray[np.float64]:
        """``h_0`` repeated for ``batch`` trajectories, shape ``(B, H)``."""
        return np.tile(self.initial_hidden(), (batch, 1))

    def run(self, states: ArrayLike) -> OracleTrace:
        """Scores one trajectory ``(T, D)`` with the scalar :meth:`step` (the reference path)."""
        s = self._check_states(np.asarray(states, dtype=np.float64), ndim=2)
        hidden = self.initial_hidden()
        hiddens = np.zeros((s.shape[0], self.hidden_size))
        rewards = np.zeros(s.shape[0])
        for t in range(s.shape[0]):
            hidden, rewards[t] = self.step(hidden, s[t])
            hiddens[t] = hidden
        return OracleTrace(hidden=hiddens, rewards=rewards)

    def run_batch(
        self, states: NDArray[np.floating], lengths: ArrayLike | None = None
    ) -> OracleTrace:
        """Scores a padded batch ``(B, T, D)`` with :meth:`step_batch`, one time step at a time.

        Args:
            states: the trajectories, zero-padded past each length.
            lengths: ``(B,)`` valid steps per trajectory; all ``T`` when omitted.
        """
        s = self._check_states(np.asarray(states, dtype=np.float64), ndim=3)
        b, t_max = s.shape[:2]
        valid = _valid_mask(b, t_max, lengths)
        hidden = self.initial_hidden_batch(b)
        hiddens = np.zeros((b, t_max, self.hidden_size))
        rewards = np.zeros((b, t_max))
        for t in range(t_max):
            hidden, rewards[:, t] = self.step_batch(hidden, s[:, t])
            hiddens[:, t] = hidden
        hiddens[~valid] = 0.0
        rewards[~valid] = 0.0
        return OracleTrace(hidden=hiddens, rewards=rewards)

    def _check_states(self, states: NDArray[np.float64], *, ndim: int) -> NDArray[np.float64]:
        if states.ndim != ndim or states.shape[-1] != self.obs_dim:
            names = ", ".join(self.obs_names)
            want = "(T, D)" if ndim == 2 else "(B, T, D)"
            raise ValueError(
                f"expected states of shape {want} with D = {self.obs_dim}, got {states.shape}: "
                f"the {self.name} task observes [{names}]"
            )
        return states


def _valid_mask(batch: int, t_max: int, lengths: ArrayLike | None) -> NDArray[np.bool_]:
    if lengths is None:
        return np.ones((batch, t_max), dtype=bool)
    lens = np.asarray(lengths, dtype=np.int64)
    if lens.shape != (batch,) or (lens < 0).any() or (lens > t_max).any():
        raise ValueError(f"lengths must be {batch} integers in [0, {t_max}], got {lens!r}")
    mask: NDArray[np.bool_] = np.arange(t_max)[None, :] < lens[:, None]
    return mask
