"""Properties every architecture must have: sizes, streaming = forward, padding, rewards."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spectator.models import (
    ARCHITECTURES,
    CSCInstanceSpaceLSTM,
    EmbeddingSpaceLSTM,
    InstanceSpaceLSTM,
    InstanceSpaceNN,
    MILRewardModel,
    ModelConfig,
    build_model,
)

# The paper's architectures, counted from Early et al. 2022, appendix tables A8–A11 and A13–A16
# (learnt h0/c0 and both LSTM bias vectors included).
PAPER_PARAMETERS = {
    ("isnn", "nav2d"): 4_929,
    ("emb", "nav2d"): 4_261,
    ("ins", "nav2d"): 4_261,
    ("csc", "nav2d"): 5_285,
    ("isnn", "lunar"): 19_841,
    ("emb", "lunar"): 16_421,
    ("ins", "lunar"): 16_421,
    ("csc", "lunar"): 20_517,
}


@pytest.mark.parametrize(("arch", "preset"), sorted(PAPER_PARAMETERS))
def test_parameter_counts_match_the_paper(arch: str, preset: str) -> None:
    model = build_model(ModelConfig.from_preset(arch, preset))  # type: ignore[arg-type]
    assert sum(p.numel() for p in model.parameters()) == PAPER_PARAMETERS[(arch, preset)]


def test_classes_by_name() -> None:
    classes = {
        "isnn": InstanceSpaceNN,
        "emb": EmbeddingSpaceLSTM,
        "ins": InstanceSpaceLSTM,
        "csc": CSCInstanceSpaceLSTM,
    }
    for arch in ARCHITECTURES:
        assert type(build_model(ModelConfig.from_preset(arch, "toy"))) is classes[arch]


def _bags(model: MILRewardModel, rng: np.random.Generator, lengths: list[int]) -> torch.Tensor:
    D = model.config.obs_dim
    x = rng.normal(0, 1.5, size=(len(lengths), max(lengths), D)).astype(np.float32)
    return torch.from_numpy(x)


def test_streaming_equals_forward(model: MILRewardModel, rng: np.random.Generator) -> None:
    T = 60
    x = _bags(model, rng, [T, T, T])
    with torch.inference_mode():
        out = model(x, torch.full((3,), T))
        state = model.initial_state(3)
        rewards, hidden = [], []
        for t in range(T):
            r, state = model.step(x[:, t], state)
            rewards.append(r)
            hidden.append(state.h)
    streamed = torch.stack(rewards, 1)  # B,T
    assert torch.allclose(streamed, out.rewards, atol=1e-5 * model.config.label_scale, rtol=0)
    assert torch.allclose(torch.stack(hidden, 1), out.hidden, atol=1e-5, rtol=0)
    assert torch.allclose(streamed.sum(1), out.returns, atol=1e-4 * model.config.label_scale)
    # Rewards really vary over time (a model emitting a constant would pass trivially).
    assert out.rewards.std() > 1e-3


def test_padding_does_not_change_outputs(model: MILRewardModel, rng: np.random.Generator) -> None:
    lengths = [7, 25, 1, 13]
    x = _bags(model, rng, lengths)
    with torch.inference_mode():
        padded = model(x, torch.tensor(lengths))
        garbage = x.clone()
        for i, n in enumerate(lengths):
            garbage[i, n:] = 1e3  # anything past the length must be ignored
        again = model(garbage, torch.tensor(lengths))
        for i, n in enumerate(lengths):
            alone = model(x[i : i + 1, :n], torch.tensor([n]))
            assert torch.allclose(padded.rewards[i, :n], alone.rewards[0], atol=1e-5 * 100)
            assert torch.allclose(padded.returns[i], alone.returns[0], atol=1e-4 * 100)
            assert torch.allclose(padded.hidden[i, :n], alone.hidden[0], atol=1e-6)
            assert (padded.rewards[i, n:] == 0).all()
            assert (padded.hidden[i, n:] == 0).all()
    assert torch.equal(padded.rewards, again.rewards)
    assert torch.equal(padded.returns, again.returns)


def test_hidden_size(model: MILRewardModel) -> None:
    expected = 0 if model.config.arch == "isnn" else 2
    assert model.hidden_size == expected
    assert model.initial_state(5).h.shape == (5, expected)


def test_learnt_initial_state_is_used(rng: np.random.Generator) -> None:
    model = build_model(ModelConfig.from_preset("ins", "nav2d")).eval()
    x = torch.from_numpy(rng.normal(size=(2, 10, 2)).astype(np.float32))
    lengths = torch.tensor([10, 10])
    with torch.inference_mode():
        before = model(x, lengths).rewards.clone()
        model.h0.fill_(0.7)
        model.c0.fill_(-0.3)
        after = model(x, lengths).rewards
        assert torch.allclose(model.initial_state(1).h, torch.full((1, 2), 0.7))
    assert not torch.allclose(before, after)


def test_embedding_lstm_rewards_are_differences_of_cumulative(rng: np.random.Generator) -> None:
    from tests.models.conftest import make_model

    model = make_model("emb", "nav2d")
    x = torch.from_numpy(rng.normal(size=(1, 12, 2)).astype(np.float32))
    with torch.inference_mode():
        out = model(x, torch.tensor([12]))
        cumulative = torch.stack(
            [model(x[:, : t + 1], torch.tensor([t + 1])).returns[0] for t in range(12)]
        )
    assert torch.allclose(out.rewards[0].cumsum(0), cumulative, atol=1e-5)
    assert torch.allclose(out.returns[0], cumulative[-1])


def test_lunar_output_activation_is_leaky_relu_in_both_paths(rng: np.random.Generator) -> None:
    from tests.models.conftest import make_model

    model = make_model("ins", "lunar")
    with torch.no_grad():
        model.head[-1].bias.fill_(-50.0)  # push every output negative
    x = torch.from_numpy(rng.normal(size=(2, 20, 8)).astype(np.float32))
    with torch.inference_mode():
        out = model(x, torch.tensor([20, 20]))
        r, _ = model.step(x[:, 0], model.initial_state(2))
    assert (out.rewards < 0).all()
    # LeakyReLU(1e-6) times the label scale 100: tiny negatives, not -50 * 100.
    assert out.rewards.min() > -1.0
    assert torch.allclose(r, out.rewards[:, 0], atol=1e-7)


def test_wrong_observation_length_says_what_is_expected() -> None:
    model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
    with pytest.raises(ValueError, match=r"length 2, got 3.*\[x, y\]"):
        model(torch.zeros(1, 4, 3), torch.tensor([4]))
    with pytest.raises(ValueError, match="length 2, got 3"):
        model.step(torch.zeros(1, 3), model.initial_state(1))


def test_dropout_acts_in_training_only(rng: np.random.Generator) -> None:
    model = build_model(ModelConfig.from_preset("csc", "nav2d"))
    x = torch.from_numpy(rng.normal(size=(4, 30, 2)).astype(np.float32))
    lengths = torch.full((4,), 30)
    model.train()
    a, b = model(x, lengths).rewards, model(x, lengths).rewards
    assert not torch.allclose(a, b)
    model.eval()
    assert torch.equal(model(x, lengths).rewards, model(x, lengths).rewards)
