"""The toy datasets (Early et al. 2022, appendix D.1): oracles by hand, generators, and the
original data's statistics."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from spectator.tasks import (
    DialOracle,
    HiddenStateOracle,
    PushSwitchOracle,
    ToggleSwitchOracle,
    ToyBags,
    dial_bags,
    push_switch_bags,
    toggle_switch_bags,
)


def test_push_flips_the_switch_before_paying_and_pays_while_on() -> None:
    bag = np.array([[0, 0.5], [1, 0.5], [0, 0.25], [0, 0.5], [1, 0.5], [0, 0.5]])
    on = PushSwitchOracle().run(bag)
    np.testing.assert_array_equal(on.hidden[:, 0], [0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(on.rewards, [0, 0.5, 0.25, 0.5, 0, 0])
    off = PushSwitchOracle("off").run(bag)  # the appendix D.1 text: "v if ts = 0"
    np.testing.assert_array_equal(off.rewards, [0.5, 0, 0, 0, 0.5, 0.5])


def test_dial_moves_before_paying_d_plus_v_or_d_times_v() -> None:
    bag = np.array([[0.0, 0.1], [0.3, 0.2], [0.0, -0.1], [-0.5, 0.0]])
    total = DialOracle().run(bag)
    np.testing.assert_allclose(total.hidden[:, 0], [0.0, 0.3, 0.3, -0.2])
    np.testing.assert_allclose(total.rewards, [0.1, 0.5, 0.2, -0.2])
    product = DialOracle("product").run(bag)
    np.testing.assert_allclose(product.rewards, [0.0, 0.06, -0.03, 0.0], atol=1e-15)


def test_toggle_pays_switch_times_value() -> None:
    bag = np.array([[1, 0.7], [0, 0.9], [1, 0.2]])
    np.testing.assert_allclose(ToggleSwitchOracle().run(bag).rewards, [0.7, 0.0, 0.2])


def test_bad_variant_names_are_refused() -> None:
    with pytest.raises(ValueError, match="pays_when"):
        PushSwitchOracle("sometimes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="reward"):
        DialOracle("ratio")  # type: ignore[arg-type]


@pytest.mark.parametrize("make", [toggle_switch_bags, push_switch_bags, dial_bags])
def test_bags_have_10_to_20_instances_zero_padded(
    make: Callable[..., ToyBags], rng: np.random.Generator
) -> None:
    bags = make(3000, rng)
    assert bags.observations.shape == (3000, 20, 2) and bags.observations.dtype == np.float32
    assert bags.lengths.min() == 10 and bags.lengths.max() == 20
    assert np.bincount(bags.lengths)[10:].min() > 200  # all 11 lengths, roughly uniform
    pad = np.arange(20)[None, :] >= bags.lengths[:, None]
    assert (bags.observations[pad] == 0).all()


def test_change_probability_is_0_2(rng: np.random.Generator) -> None:
    push = push_switch_bags(3000, rng)
    dial = dial_bags(3000, rng)
    valid = np.arange(20)[None, :] < push.lengths[:, None]
    assert push.observations[..., 0][valid].mean() == pytest.approx(0.2, abs=0.01)
    valid = np.arange(20)[None, :] < dial.lengths[:, None]
    moves = dial.observations[..., 0][valid]
    assert (moves != 0).mean() == pytest.approx(0.2, abs=0.01)
    assert moves.min() >= -0.5 and moves.max() < 0.5


def test_toggle_switch_carries_over_from_one_bag_to_the_next(rng: np.random.Generator) -> None:
    bags = toggle_switch_bags(3000, rng)
    switch = bags.observations[..., 0]
    first = switch[:, 0]
    last = switch[np.arange(3000), bags.lengths - 1]
    assert first[0] in (0.0, 1.0)
    # A bag's first switch is the previous bag's last one unless it flipped (probability 0.2).
    assert (first[1:] == last[:-1]).mean() == pytest.approx(0.8, abs=0.03)
    fresh = toggle_switch_bags(3000, rng, carry_over=False)
    assert fresh.observations[:, 0, 0].mean() == pytest.approx(0.2, abs=0.03)  # starts off


# The original data's bag returns, mean (std) over 5000 bags. The tolerances allow the sampling
# error of one 5000-bag draw (about 0.03–0.07 on the mean); the dial's quoted std, 4.79, sits below
# its population value (4.95 = sqrt(E_n[Σ_{k≤n} k² / 60 + n / 12]) for n ~ U{10..20}), so its
# tolerance is wider. The text's variants miss these numbers.
ORIGINAL = {
    "toggle_switch": (3.69, 2.12, 0.15, 0.1),
    "push_switch": (3.35, 2.07, 0.15, 0.1),
    "dial": (0.01, 4.79, 0.3, 0.3),
}


def _returns(oracle: HiddenStateOracle, bags: ToyBags) -> np.ndarray:
    return oracle.run_batch(bags.observations, bags.lengths).returns


def _matches(task: str, returns: np.ndarray) -> bool:
    mean, std, mean_tol, std_tol = ORIGINAL[task]
    return bool(abs(returns.mean() - mean) <= mean_tol and abs(returns.std() - std) <= std_tol)


def test_generated_returns_match_the_original_data() -> None:
    rng = np.random.default_rng(0)
    assert _matches("toggle_switch", _returns(ToggleSwitchOracle(), toggle_switch_bags(5000, rng)))
    assert _matches("push_switch", _returns(PushSwitchOracle(), push_switch_bags(5000, rng)))
    assert _matches("dial", _returns(DialOracle(), dial_bags(5000, rng)))


def test_the_text_variants_do_not_match_the_original_data() -> None:
    rng = np.random.default_rng(0)
    fresh = toggle_switch_bags(5000, rng, carry_over=False)
    assert not _matches("toggle_switch", _returns(ToggleSwitchOracle(), fresh))
    assert not _matches(
        "push_switch", _returns(PushSwitchOracle("off"), push_switch_bags(5000, rng))
    )
    assert not _matches("dial", _returns(DialOracle("product"), dial_bags(5000, rng)))
