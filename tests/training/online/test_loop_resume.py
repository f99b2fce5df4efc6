"""Killing the loop and starting it again: no label lost or asked twice, the agent and its
replay buffer restored from their checkpoint; and the state's crash windows one by one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from loop_helpers import FlashEnv, flash_return, small_config

from spectator.client import RewardClient
from spectator.training.online import LoopState, OnlineLoop, OracleLabeller, StatusLog
from spectator.training.online.labelling import LabelRounds
from spectator.training.online.own_server import OwnServer

HERE = Path(__file__).parent


def _state(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


# A real server, a loop and its retrain processes: about 30 s on an idle machine, 110 s
# measured under a load of 9 on two cores.
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_killed_loop_resumes_without_losing_or_repeating_a_label(
    tmp_path: Path, server: OwnServer
) -> None:
    loop_dir, models = tmp_path / "loop", tmp_path / "models"
    labels = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    with (tmp_path / "child.log").open("wb") as log:
        child = subprocess.Popen(
            [sys.executable, str(HERE / "run_small_loop.py"), str(loop_dir), server.url,
             str(models), labels],
            cwd=HERE, start_new_session=True, stdout=subprocess.DEVNULL, stderr=log,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline:
            state = _state(loop_dir / "state.json")
            if len(state.get("sent", [])) >= 20 and state.get("env_steps", 0) > 0:
                break
            assert child.poll() is None, (tmp_path / "child.log").read_text()[-3000:]
            time.sleep(0.2)
        else:
            pytest.fail("the loop did not label 20 episodes in time")
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)  # the loop and its retrain, by group
        child.wait(10)
    before = _state(loop_dir / "state.json")
    checkpoint_steps = before["env_steps"]

    config = small_config(
        loop_dir, server=server.url, models_dir=models, label_store=labels,
        env_steps=checkpoint_steps + 400, sync_retrain=False,
    )  # fmt: skip
    loop = OnlineLoop(config, labeller=OracleLabeller(flash_return), env_fn=FlashEnv, echo=None)
    summary = loop.run()
    after = _state(loop_dir / "state.json")

    assert set(before["sent"]) <= set(after["sent"])
    assert set(before["asked"]) | set(before["answered"]) <= set(after["sent"]) | set(
        after["skipped"]
    )
    assert len(after["sent"]) == len(set(after["sent"])) == 40 == summary.labels
    assert after["asked"] == {} and after["answered"] == {}
    with RewardClient(server.url) as rc:
        assert rc.task("flash")["labels"]["return"] == 40
    resume = next(r for r in StatusLog(loop_dir / "status.jsonl").read() if r["event"] == "resume")
    assert resume["agent_steps"] == checkpoint_steps  # the agent came back from its save
    # and so did its transitions: all but the one of the step it was saved at, which SB3
    # stores after the callback that saves
    assert resume["buffer_transitions"] == checkpoint_steps - 1
    assert after["starts"] == 2
    ids = [json.loads(line)["episode_id"] for line in (loop_dir / "episodes.jsonl").open()]
    assert len(ids) == len(set(ids))
    assert any(i.startswith("loop-t0-s2-") for i in ids)


class _Crash(BaseException):
    """Stands in for the process dying at that instant."""


def _stored_episodes(url: str, n: int) -> None:
    env = FlashEnv()
    rng = np.random.default_rng(0)
    episodes = []
    for k in range(n):
        obs, _ = env.reset(seed=k)
        states, done = [obs], False
        while not done:
            obs, _, _, truncated, _ = env.step(int(rng.integers(2)))
            done = truncated
            if not done:
                states.append(obs)
        episodes.append({"observations": np.stack(states), "episode_id": f"ep-{k:03d}"})
    with RewardClient(url) as rc:
        rc.create_task("flash", 2)
        rc.add_episodes("flash", episodes)


def _rounds(rc: RewardClient, state: LoopState, path: Path, labeller: Any, store: str) -> Any:
    return LabelRounds(
        client=rc, labeller=labeller, state=state, save=lambda: state.save(path), task="flash",
        kind="return", label_store=store, budget=12, per_round=6, strategy="random",
        query_model=None, seed=0,
    )  # fmt: skip


def test_each_crash_window_neither_loses_nor_repeats(tmp_path: Path, server: OwnServer) -> None:
    store = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    _stored_episodes(server.url, 30)
    path = tmp_path / "state.json"
    oracle = OracleLabeller(flash_return)

    class DiesBeforeAnswering:
        source, passive = "oracle", False

        def answer(self, queries: Any) -> Any:
            raise _Crash

    with RewardClient(server.url) as rc:
        # 1. asked, then the process dies before the labeller answered
        with pytest.raises(_Crash):
            _rounds(rc, LoopState(), path, DiesBeforeAnswering(), store).run()
        asked = set(LoopState.load(path).asked)
        assert len(asked) == 6
        state = LoopState.load(path)
        rounds = _rounds(rc, state, path, oracle, store)
        calls: list[list[str]] = []
        real = oracle.answer
        oracle.answer = lambda qs: calls.append([q.query_id for q in qs]) or real(qs)  # type: ignore[method-assign]
        rounds.run()
        assert set(calls[0]) >= asked  # the same queries went to the labeller again, first
        assert set(state.sent) >= asked and not state.asked
        assert len(state.sent) == 12  # and the round's new ones, up to the budget

    path2 = tmp_path / "state2.json"
    store_calls: list[str] = []
    with RewardClient(server.url) as rc:
        # 2. answered, then the process dies after the store took the first label
        state = LoopState()
        rounds = _rounds(rc, state, path2, OracleLabeller(flash_return), store)
        rounds.budget = 18
        original = rounds._store

        def store_once_then_die(item: dict[str, Any]) -> None:
            if store_calls:
                raise _Crash
            store_calls.append(item["episodes"][0])
            original(item)

        rounds._store = store_once_then_die  # type: ignore[method-assign]
        with pytest.raises(_Crash):
            rounds.run()
        saved = LoopState.load(path2)
        assert len(saved.answered) == 6 and not saved.sent
        resumed = _rounds(rc, saved, path2, OracleLabeller(flash_return), store)
        resumed.budget = 18
        resumed.send_answered()
        assert len(saved.sent) == 6 and not saved.answered
        counts = rc.task("flash")["labels"]["return"]
        assert counts == 18  # 12 from the first part, 6 here: the first one stored once


def test_people_labels_are_counted_from_the_store(tmp_path: Path, server: OwnServer) -> None:
    """With people labelling, the loop asks nothing and counts the task's labels of its kind
    that arrived in the store since its first start."""
    from spectator.training.online import PeopleLabeller

    store = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    _stored_episodes(server.url, 6)
    with RewardClient(server.url) as rc:
        rc.label_episode("ep-000", 1.0, source="before")
        state = LoopState()
        rounds = _rounds(rc, state, tmp_path / "s.json", PeopleLabeller(), store)
        state.people_base = rounds.stored_labels()
        assert rounds.run().asked == 0 and rounds.used() == 0
        for k in (1, 2, 3):
            rc.label_episode(f"ep-{k:03d}", float(k), source="alice")
        rc.prefer("flash", "ep-004", "ep-005", "a")  # another kind: not counted
        assert rounds.used() == 3
        assert state.asked == {} and state.sent == []
