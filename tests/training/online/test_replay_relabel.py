"""EpisodeReplayBuffer: raw states kept per episode past the circular overwrite, relabelling
rewrites r, h_{t-1} and h_t from the rescored episodes, stale episodes are found."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from spectator.training.online import EpisodeReplayBuffer


@dataclass
class _Scored:
    rewards: list[np.ndarray]
    hidden: list[np.ndarray]


class _FakeClient:
    """Scores a trajectory (T, 1) as rewards 10·x and h = (x, t): easy to check."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int, int]] = []

    def rewards(self, model: str, trajectories: list[np.ndarray], *, version: int) -> _Scored:
        self.calls.append((model, version, len(trajectories)))
        rewards = [10 * x[:, 0] + version for x in trajectories]
        hidden = [np.stack([x[:, 0], np.arange(len(x))], axis=1) for x in trajectories]
        return _Scored(rewards, hidden)


def _buffer(size: int) -> EpisodeReplayBuffer:
    space = spaces.Box(-np.inf, np.inf, (3,), np.float32)  # [x ; h1, h2]
    return EpisodeReplayBuffer(size, space, spaces.Discrete(2), device="cpu", raw_dim=1)


def _run(buffer: EpisodeReplayBuffer, episode: str, xs: list[float], version: Any) -> None:
    for t in range(len(xs) - 1):
        obs = np.array([[xs[t], -1.0, -1.0]], np.float32)
        nxt = np.array([[xs[t + 1], -1.0, -1.0]], np.float32)
        done = np.array([t == len(xs) - 2])
        info = {"spectator_loop": (episode, t, version)}
        buffer.add(obs, nxt, np.array([[0]]), np.array([0.0]), done, [info])


def test_relabel_rewrites_rewards_and_hidden_states() -> None:
    buffer = _buffer(100)
    _run(buffer, "a", [0.1, 0.2, 0.3, 0.4], None)
    _run(buffer, "b", [0.5, 0.6, 0.7], None)
    client = _FakeClient()
    h0 = np.array([7.0, 7.0], np.float32)
    done = buffer.relabel(client, "m-csc", 2, h0)  # type: ignore[arg-type]
    assert (done.episodes, done.transitions, done.requests) == (2, 5, 1)
    assert buffer.version == 2
    np.testing.assert_allclose(buffer.rewards[:5, 0], [3, 4, 5, 7, 8])  # 10 x_t + 2
    np.testing.assert_allclose(buffer.observations[0, 0, 1:], h0)  # t = 0: h0
    np.testing.assert_allclose(buffer.observations[1, 0, 1:], [0.1, 0])  # h_0
    np.testing.assert_allclose(buffer.next_observations[1, 0, 1:], [0.2, 1])  # h_1
    np.testing.assert_allclose(buffer.observations[:5, 0, 0], [0.1, 0.2, 0.3, 0.5, 0.6])


def test_raw_states_outlive_the_overwritten_transitions() -> None:
    buffer = _buffer(4)
    _run(buffer, "a", [0.1, 0.2, 0.3, 0.4, 0.5], None)  # 4 transitions fill it
    _run(buffer, "b", [0.6, 0.7, 0.8], None)  # overwrite a's first two
    assert list(buffer.stored) == [0, 1]
    assert len(buffer.stored[0].states) == 4  # s_0 … s_3 kept, though t = 0, 1 are gone
    buffer.relabel(_FakeClient(), "m-csc", 1, np.zeros(2, np.float32))  # type: ignore[arg-type]
    # a's t = 2 (at position 2) gets h_1 of the whole episode, rescored from s_0
    np.testing.assert_allclose(buffer.observations[2, 0, 1:], [0.2, 1])
    _run(buffer, "c", [0.9, 1.0, 1.1], None)  # the last of a's transitions go
    assert 0 not in buffer.stored and "a" not in buffer.keys


def test_episodes_of_an_older_version_are_stale_once_they_end() -> None:
    buffer = _buffer(100)
    _run(buffer, "a", [0.1, 0.2, 0.3], 1)
    buffer.relabel(_FakeClient(), "m-csc", 2, np.zeros(2, np.float32))  # type: ignore[arg-type]
    assert buffer.stale_finished() == []
    # "b" started on v1 before v2 landed: its transitions keep coming on v1
    _run(buffer, "b", [0.4, 0.5, 0.6], 1)
    assert buffer.stale_finished() == [1]
    client = _FakeClient()
    buffer.relabel(client, "m-csc", 2, np.zeros(2, np.float32), [1])  # type: ignore[arg-type]
    assert client.calls == [("m-csc", 2, 1)]
    assert buffer.stale_finished() == []
