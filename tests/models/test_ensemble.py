"""Ensembles: K members served as one; mean and std equal the members run one by one,
streaming equals the whole-bag forward, and checkpoints hold every member under one hash."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from spectator.models import (
    ARCHITECTURES,
    CheckpointError,
    CheckpointIntegrityError,
    EnsembleNumpyStepper,
    EnsembleRewardModel,
    MILRewardModel,
    NumpyStepper,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from tests.models.conftest import make_model

ATOL = 1e-5
SHIPPED = (
    Path(__file__).resolve().parents[2] / "models" / "checkpoints" / "key-csc" / "v2.safetensors"
)


def _members(arch: str, k: int = 3, preset: str = "toy") -> list[MILRewardModel]:
    """K members of one architecture, each with its own weights and normaliser."""
    return [make_model(arch, preset, seed=10 + i) for i in range(k)]


def _saved(members: list[MILRewardModel], tmp_path: Path) -> Path:
    path = tmp_path / "ens.safetensors"
    save_checkpoint(EnsembleRewardModel(members), path, task="key", version=2)
    return path


def _one_by_one(members: list[MILRewardModel], obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each member stepped alone through obs (B, T, D): rewards (K, B, T), h (B, T, K·H)."""
    B, T, _ = obs.shape
    rewards, hidden = [], []
    with torch.inference_mode():
        for m in members:
            state = m.initial_state(B)
            r, h = [], []
            for t in range(T):
                reward, state = m.step(torch.from_numpy(obs[:, t]), state)
                r.append(reward.numpy())
                h.append(state.h.numpy())
            rewards.append(np.stack(r, 1))
            hidden.append(np.stack(h, 1))
    return np.stack(rewards), np.concatenate(hidden, axis=-1)


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_an_ensemble_streams_the_mean_and_std_of_its_members(
    arch: str, tmp_path: Path, rng: np.random.Generator
) -> None:
    members = _members(arch)
    ensemble = load_checkpoint(_saved(members, tmp_path)).model
    assert isinstance(ensemble, EnsembleRewardModel)
    obs = rng.normal(size=(4, 9, 2)).astype(np.float32)  # B,T,D
    rewards, hidden = _one_by_one(members, obs)
    state = ensemble.initial_state(4)
    with torch.inference_mode():
        for t in range(obs.shape[1]):
            x = torch.from_numpy(obs[:, t])
            mean, std, after = ensemble.step_with_std(x, state)
            plain, plain_state = ensemble.step(x, state)
            state = after
            np.testing.assert_allclose(mean.numpy(), rewards[:, :, t].mean(0), atol=ATOL)
            np.testing.assert_allclose(std.numpy(), rewards[:, :, t].std(0, ddof=1), atol=ATOL)
            np.testing.assert_array_equal(plain.numpy(), mean.numpy())
            for a, b in zip(plain_state, after, strict=True):
                np.testing.assert_array_equal(a.numpy(), b.numpy())
            np.testing.assert_allclose(state.h.numpy(), hidden[:, t], atol=ATOL)
    assert ensemble.hidden_size == 3 * members[0].hidden_size


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_forward_equals_step(arch: str, rng: np.random.Generator) -> None:
    ensemble = EnsembleRewardModel(_members(arch, preset="nav2d")).eval()
    obs = rng.normal(size=(3, 7, 2)).astype(np.float32)
    lengths = np.array([7, 4, 1])
    with torch.inference_mode():
        out = ensemble(torch.from_numpy(obs), torch.from_numpy(lengths))
        state = ensemble.initial_state(3)
        for t in range(7):
            reward, state = ensemble.step(torch.from_numpy(obs[:, t]), state)
            live = lengths > t
            np.testing.assert_allclose(reward.numpy()[live], out.rewards[live, t], atol=ATOL)
            np.testing.assert_allclose(state.h.numpy()[live], out.hidden[live, t], atol=ATOL)
    assert out.hidden.shape == (3, 7, ensemble.hidden_size)
    np.testing.assert_allclose(out.returns.numpy(), out.rewards.sum(1).numpy(), atol=ATOL)


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_predict_with_std_matches_the_members(arch: str, rng: np.random.Generator) -> None:
    members = _members(arch, k=4)
    ensemble = EnsembleRewardModel(members)
    trajectories = [rng.normal(size=(n, 2)) for n in (5, 1, 8)]
    got = ensemble.predict_with_std(trajectories)
    plain = ensemble.predict(trajectories)
    each = [m.predict(trajectories) for m in members]
    for i, p in enumerate(got):
        rewards = np.stack([e[i].rewards for e in each])  # K,T
        returns = np.array([e[i].returns for e in each])
        np.testing.assert_allclose(p.rewards, rewards.mean(0), atol=ATOL)
        np.testing.assert_allclose(p.reward_std, rewards.std(0, ddof=1), atol=ATOL)
        np.testing.assert_allclose(p.returns, returns.mean(), atol=ATOL)
        np.testing.assert_allclose(p.return_std, returns.std(ddof=1), atol=ATOL)
        np.testing.assert_allclose(p.hidden, np.concatenate([e[i].hidden for e in each], -1))
        np.testing.assert_array_equal(p.rewards, plain[i].rewards)
        np.testing.assert_array_equal(p.hidden, plain[i].hidden)


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_the_numpy_stepper_equals_the_torch_step(arch: str, rng: np.random.Generator) -> None:
    ensemble = EnsembleRewardModel(_members(arch, preset="nav2d"))
    stepper = NumpyStepper.from_model(ensemble)
    assert isinstance(stepper, EnsembleNumpyStepper)
    obs = rng.normal(size=(5, 6, 2)).astype(np.float32)
    h, c, prev = stepper.initial_state(5)
    state = ensemble.initial_state(5)
    np.testing.assert_array_equal(h, state.h.numpy())
    for t in range(6):
        mean, std, state = ensemble.step_with_std(torch.from_numpy(obs[:, t]), state)
        r_only, *_ = stepper.step(obs[:, t], h, c, prev)
        r, s, h, c, prev = stepper.step_with_std(obs[:, t], h, c, prev)
        np.testing.assert_array_equal(r_only, r)
        for a, b in ((r, mean), (s, std), (h, state.h), (c, state.c), (prev, state.prev)):
            assert a.dtype == np.float32
            np.testing.assert_allclose(a, b.detach().numpy(), atol=ATOL)


def test_one_member_has_std_zero(rng: np.random.Generator) -> None:
    [member] = _members("emb", k=1)
    ensemble = EnsembleRewardModel([member])
    obs = rng.normal(size=(6, 2)).astype(np.float32)
    [p] = ensemble.predict_with_std([obs])
    [alone] = member.predict([obs])
    assert np.all(p.reward_std == 0) and p.return_std == 0
    np.testing.assert_allclose(p.rewards, alone.rewards, atol=ATOL)
    state = ensemble.initial_state(1)
    for t in range(6):
        _, std, state = ensemble.step_with_std(torch.from_numpy(obs[t : t + 1]), state)
        assert float(std) == 0.0


def test_save_load_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    members = _members("csc", k=3, preset="nav2d")
    path = tmp_path / "key-ens-csc" / "v1.safetensors"
    save_checkpoint(EnsembleRewardModel(members), path, task="key", metrics={"x": 1.0})
    loaded = load_checkpoint(path)
    model = loaded.model
    assert isinstance(model, EnsembleRewardModel) and not model.training
    assert loaded.name == "key-ens-csc" and loaded.member_count == 3 and loaded.version == 1
    assert model.configs == tuple(m.config for m in members)  # each its own normaliser
    assert len({c.normaliser for c in model.configs}) == 3
    meta = loaded.metadata
    assert meta["members"] == 3 and meta["variant"] == "ens" and meta["format_version"] == 2
    assert meta["model"] == members[0].config.to_dict()
    assert meta["parameters"] == sum(p.numel() for m in members for p in m.parameters())
    names = read_checkpoint(path).tensors
    assert all(n.startswith(("members.0.", "members.1.", "members.2.")) for n in names)
    trajectories = [rng.normal(size=(n, 2)) for n in (4, 9)]
    before = EnsembleRewardModel(members).predict_with_std(trajectories)
    for a, b in zip(before, model.predict_with_std(trajectories), strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_a_variant_names_the_served_model(tmp_path: Path) -> None:
    ensemble = EnsembleRewardModel(_members("ins", k=2))
    save_checkpoint(ensemble, tmp_path / "a.safetensors", task="lunar_lander", variant="ens5")
    assert load_checkpoint(tmp_path / "a.safetensors").name == "lunar_lander-ens5-ins"
    with pytest.raises(CheckpointError, match="variant"):
        save_checkpoint(ensemble, tmp_path / "b.safetensors", task="key", variant="Ens-5")


def test_tampering_with_one_member_is_refused(tmp_path: Path) -> None:
    path = _saved(_members("csc"), tmp_path)
    blob = bytearray(path.read_bytes())
    (header_len,) = struct.unpack("<Q", blob[:8])
    start, _ = json.loads(blob[8 : 8 + header_len])["members.2.h0"]["data_offsets"]
    blob[8 + header_len + start] ^= 0x01  # one bit of member 2's h0
    path.write_bytes(bytes(blob))
    with pytest.raises(CheckpointIntegrityError, match="integrity check"):
        load_checkpoint(path)


def test_a_single_model_checkpoint_loads_as_before(tmp_path: Path) -> None:
    shipped = load_checkpoint(SHIPPED)
    assert type(shipped.model).__name__ == "CSCInstanceSpaceLSTM"
    assert not isinstance(shipped.model, EnsembleRewardModel)
    assert shipped.name == "key-csc" and shipped.member_count == 1
    assert "members" not in shipped.metadata and shipped.metadata["format_version"] == 1
    assert not isinstance(NumpyStepper.from_model(shipped.model), EnsembleNumpyStepper)
    # A single model saved today is still format 1, without a variant, under its old name.
    save_checkpoint(shipped.model, tmp_path / "m.safetensors", task="key")
    again = load_checkpoint(tmp_path / "m.safetensors")
    assert again.metadata["format_version"] == 1 and "variant" not in again.metadata
    assert again.name == "key-csc" and type(again.model) is type(shipped.model)


def test_members_must_share_everything_but_the_normaliser() -> None:
    with pytest.raises(ValueError, match="member 1 differs"):
        EnsembleRewardModel([make_model("csc", "toy"), make_model("csc", "nav2d")])
    with pytest.raises(ValueError, match="member 1 differs"):
        EnsembleRewardModel([make_model("csc", "toy"), make_model("ins", "toy")])
    with pytest.raises(ValueError, match="at least one"):
        EnsembleRewardModel([])


def test_the_stack_follows_changed_weights(rng: np.random.Generator) -> None:
    members = _members("csc", k=2)
    ensemble = EnsembleRewardModel(members)
    x = torch.from_numpy(rng.normal(size=(2, 2)).astype(np.float32))
    with torch.no_grad():
        ensemble.step(x, ensemble.initial_state(2))  # builds the stack
        members[1].head[-1].bias.add_(1.0)
        reward, _ = ensemble.step(x, ensemble.initial_state(2))
        alone = [m.step(x, m.initial_state(2))[0] for m in members]
    np.testing.assert_allclose(reward.numpy(), torch.stack(alone).mean(0).numpy(), atol=ATOL)
