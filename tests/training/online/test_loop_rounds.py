"""The loop end to end on a toy task against a real server: two retraining rounds publish two
versions, every episode is scored by one version only, and the replay buffer follows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from loop_helpers import FlashEnv, flash_return, small_config

from spectator.client import RewardClient
from spectator.training.online import OnlineLoop, OracleLabeller, StatusLog
from spectator.training.online.own_server import OwnServer


def _episodes(directory: Path) -> list[dict[str, object]]:
    lines = (directory / "episodes.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


# A real server, a loop and its retrain processes: about 30 s on an idle machine, 110 s
# measured under a load of 9 on two cores.
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_rounds_publish_two_versions_and_no_episode_mixes_them(
    tmp_path: Path, server: OwnServer
) -> None:
    loop_dir = tmp_path / "loop"
    config = small_config(
        loop_dir,
        server=server.url,
        models_dir=tmp_path / "models",
        label_store=f"sqlite:///{tmp_path / 'labels.sqlite'}",
        final_retrain=False,
    )
    loop = OnlineLoop(config, labeller=OracleLabeller(flash_return), env_fn=FlashEnv, echo=None)
    summary = loop.run()

    assert summary.versions == [1, 2]
    assert summary.labels == 40
    assert sorted(p.name for p in (tmp_path / "models" / "flash-csc").iterdir()) == [
        "v1.safetensors",
        "v2.safetensors",
    ]
    status = StatusLog(loop_dir / "status.jsonl").read()
    published = [r for r in status if r["event"] == "version"]
    assert [r["version"] for r in published] == [1, 2]
    assert all(r["gate"]["passed"] for r in published)
    assert published[1]["gate"]["current_version"] == 1
    relabels = [r for r in status if r["event"] == "relabel"]
    assert [r["version"] for r in relabels][:2] == [1, 2]

    # Every episode was scored by the version it names, and by no other: its served return
    # is what that version gives its stored observations, not what the other one gives.
    episodes = _episodes(loop_dir)
    by_version: dict[object, list[dict[str, object]]] = {}
    for e in episodes:
        by_version.setdefault(e["version"], []).append(e)
    assert {None, 1, 2} <= set(by_version), "cold start, then both versions, ran episodes"
    assert len(by_version[2]) >= 5
    from spectator.labelstore import make_reader_engine, read_task_episodes

    engine = make_reader_engine(config.resolved_label_store())
    stored = read_task_episodes(engine, "flash")
    engine.dispose()
    with RewardClient(server.url) as rc:
        for version in (1, 2):
            mine = by_version[version][-8:]
            trajectories = [stored[str(e["episode_id"])] for e in mine]
            own = rc.rewards("flash-csc", trajectories, version=version).returns
            other = rc.rewards("flash-csc", trajectories, version=3 - version).returns
            served = np.array([e["served_return"] for e in mine])
            np.testing.assert_allclose(served, own, atol=1e-4)
            assert np.abs(served - other).max() > 1e-3
    for e in by_version[None]:
        assert e["served_return"] == 0.0  # before the first version: no reward

    # The replay buffer is under the last version: its rewards are v2's for its episodes.
    buffer = loop.agent.replay_buffer
    assert buffer.version == 2
    key = next(k for k, s in buffer.stored.items() if s.terminal is not None)
    states = np.stack(buffer.stored[key].states)
    with RewardClient(server.url) as rc:
        scored = rc.rewards("flash-csc", [states], version=2)
    rows = np.argwhere(buffer.episode_of == key)
    for pos, env in rows.tolist():
        t = buffer.step_of[pos, env]
        assert buffer.rewards[pos, env] == np.float32(scored.rewards[0][t])
        np.testing.assert_array_equal(buffer.next_observations[pos, env, 2:], scored.hidden[0][t])


# A real server, a loop and its retrain processes: about 30 s on an idle machine, 110 s
# measured under a load of 9 on two cores.
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_loop_serves_itself_and_retrains_on_its_last_labels(tmp_path: Path) -> None:
    """Without --server the loop starts and stops its own server, in its folder; with fewer
    labels than --retrain-every by the end, the final retrain makes them a model."""
    loop_dir = tmp_path / "own"
    config = small_config(
        loop_dir, budget=20, env_steps=240, labels_per_round=10, final_retrain=True,
        kind="preference",
    )  # fmt: skip
    summary = OnlineLoop(
        config, labeller=OracleLabeller(flash_return, "preference"), env_fn=FlashEnv, echo=None
    ).run()
    assert summary.labels == 15  # 5 pairs of 10 new episodes in each of 3 rounds
    assert summary.versions == [1]
    assert (loop_dir / "models" / "flash-csc" / "v1.safetensors").exists()
    assert (loop_dir / "labels.sqlite").exists()
    gate = StatusLog(loop_dir / "status.jsonl").read()
    version = next(r for r in gate if r["event"] == "version")
    assert version["gate"]["metric"] == "label_test_order_accuracy"
    assert version["labels"] == 15
    assert not any(r["event"] == "retrain-started" and r["labels"] < 15 for r in gate)
