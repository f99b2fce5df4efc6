"""Every oracle's scalar ``step`` and vectorised ``step_batch`` agree, and the interface holds."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from spectator.tasks import (
    ChargerOracle,
    DialOracle,
    HiddenStateOracle,
    KeyOracle,
    LunarLanderOracle,
    MovingOracle,
    PushSwitchOracle,
    TimerOracle,
    ToggleSwitchOracle,
)

ORACLES: list[Callable[[], HiddenStateOracle]] = [
    TimerOracle,
    MovingOracle,
    KeyOracle,
    ChargerOracle,
    LunarLanderOracle,
    ToggleSwitchOracle,
    PushSwitchOracle,
    lambda: PushSwitchOracle("off"),
    DialOracle,
    lambda: DialOracle("product"),
]


def _states(oracle: HiddenStateOracle, rng: np.random.Generator, b: int, t: int) -> np.ndarray:
    """Trajectories that visit every zone and sit exactly on box edges (in float64)."""
    if oracle.obs_dim == 8:
        s = rng.uniform(-1.0, 1.5, size=(b, t, 8))
        s[..., 6:] = rng.random((b, t, 2)) < 0.6
        s[:, :, 0] = np.where(
            rng.random((b, t)) < 0.3, rng.choice([-0.2, 0.2, -0.5, 0.5], (b, t)), s[..., 0]
        )
        s[:, :, 1] = np.where(
            rng.random((b, t)) < 0.3, rng.choice([0.75, 1.25, 0.0], (b, t)), s[..., 1]
        )
    elif oracle.name in ("toggle_switch", "push_switch"):
        s = np.stack([rng.random((b, t)) < 0.3, rng.random((b, t))], axis=-1).astype(float)
    elif oracle.name == "dial":
        s = rng.uniform(-0.5, 0.5, size=(b, t, 2))
    else:
        s = rng.random((b, t, 2))
        edges = np.array([0.1, 0.3, 0.4, 0.6, 0.7, 0.9])
        snap = rng.random((b, t, 2)) < 0.3
        s = np.where(snap, rng.choice(edges, (b, t, 2)), s)
    return s


@pytest.mark.parametrize("dtype", [np.float64, np.float32])  # float32: what the envs emit
@pytest.mark.parametrize("make", ORACLES)
def test_batch_form_equals_scalar_form(
    make: Callable[[], HiddenStateOracle], dtype: type, rng: np.random.Generator
) -> None:
    oracle = make()
    states: np.ndarray = _states(oracle, rng, b=16, t=120).astype(dtype)
    batch = oracle.run_batch(states)
    for i in range(states.shape[0]):
        scalar = oracle.run(states[i])
        np.testing.assert_allclose(batch.rewards[i], scalar.rewards, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(batch.hidden[i], scalar.hidden, rtol=1e-12, atol=1e-15)
    assert np.abs(batch.rewards).sum() > 0  # the trajectories are not all unrewarded


@pytest.mark.parametrize("make", ORACLES)
def test_hidden_states_stay_within_the_declared_bounds(
    make: Callable[[], HiddenStateOracle], rng: np.random.Generator
) -> None:
    oracle = make()
    trace = oracle.run_batch(_states(oracle, rng, b=32, t=100))
    assert (trace.hidden >= np.array(oracle.hidden_low)).all()
    assert (trace.hidden <= np.array(oracle.hidden_high)).all()
    assert oracle.initial_hidden().shape == (oracle.hidden_size,)


def test_step_does_not_modify_its_inputs() -> None:
    hidden, state = np.array([0.4, -0.02]), np.array([0.5, 0.8])
    MovingOracle().step(hidden, state)
    MovingOracle().step_batch(hidden[None], state[None])
    np.testing.assert_array_equal(hidden, [0.4, -0.02])


def test_run_batch_masks_steps_past_each_length(rng: np.random.Generator) -> None:
    states = np.tile(np.array([0.5, 0.8], dtype=np.float32), (2, 10, 1))
    trace = TimerOracle().run_batch(states, lengths=[10, 4])
    assert (trace.rewards[1, 4:] == 0).all() and (trace.hidden[1, 4:] == 0).all()
    np.testing.assert_array_equal(trace.returns, [-10.0, -4.0])


def test_wrong_state_shape_names_the_observation() -> None:
    with pytest.raises(ValueError, match=r"the key task observes \[x, y\]"):
        KeyOracle().run(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="lengths"):
        KeyOracle().run_batch(np.zeros((2, 5, 2)), lengths=[5, 6])
