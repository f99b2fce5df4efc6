"""A label database written straight through the labelstore tables, and a toy counting task:
what the tests of training from stored labels start from."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import Engine, func, insert, select

from spectator.labelstore import (
    EPISODES,
    LABELS,
    METADATA,
    RETURNS,
    TASKS,
    content_digest,
    encode_observations,
    episode_digest,
    make_engine,
)
from spectator.training.bags import Bags


def counting_episodes(
    n: int, rng: np.random.Generator, *, obs_dim: int = 3, steps: tuple[int, int] = (4, 12)
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` episodes of a counting task: feature 0 is a flag (1 on a step with probability
    0.2), the others noise; the reward is 1 on every step after the first flag, so the
    return counts the steps since it. Each is (observations (T, D), rewards (T,))."""
    episodes = []
    for _ in range(n):
        t = int(rng.integers(steps[0], steps[1] + 1))
        x = rng.normal(size=(t, obs_dim)).astype(np.float32)
        x[:, 0] = (rng.random(t) < 0.2).astype(np.float32)
        seen = np.cumsum(x[:, 0]) > 0
        rewards = np.zeros(t, np.float32)
        rewards[1:] = seen[:-1]
        episodes.append((x, rewards))
    return episodes


@dataclass
class LabelStore:
    """A SQLite label database in a test's folder, written through the labelstore tables."""

    url: str
    engine: Engine

    def add_task(self, name: str, obs_dim: int, obs_names: Sequence[str] | None = None) -> None:
        with self.engine.begin() as conn:
            conn.execute(
                insert(TASKS).values(
                    name=name, obs_dim=obs_dim,
                    obs_names=None if obs_names is None else json.dumps(list(obs_names)),
                    description=None, digest="0" * 64, created_at=time.time(),
                )
            )  # fmt: skip

    def add_episodes(
        self,
        task: str,
        episodes: Sequence[tuple[np.ndarray, np.ndarray]],
        *,
        prefix: str = "ep",
        start: int = 0,
        labelled: bool = True,
    ) -> list[str]:
        """Stores ``episodes`` as ``{prefix}-{start + i}``, each labelled with its return
        unless ``labelled`` is false; returns their ids."""
        ids = []
        with self.engine.begin() as conn:
            for i, (x, rewards) in enumerate(episodes, start=start):
                episode_id = f"{prefix}-{i}"
                conn.execute(
                    insert(EPISODES).values(
                        episode_id=episode_id, task=task, source="policy", steps=len(x),
                        obs_dim=x.shape[1], observations=encode_observations(x),
                        digest=episode_digest(task, x), session_id=None, created_at=time.time(),
                    )
                )  # fmt: skip
                if labelled:
                    conn.execute(
                        insert(RETURNS).values(
                            episode_id=episode_id, task=task,
                            return_value=float(rewards.sum()), source="oracle",
                            created_at=time.time(),
                        )
                    )  # fmt: skip
                ids.append(episode_id)
        return ids

    def add_model_labels(
        self, model: str, episodes: Sequence[tuple[np.ndarray, np.ndarray]], *, prefix: str
    ) -> None:
        """Stores ``episodes`` as model-form labels of ``model`` (``POST /v1/labels {model}``)."""
        with self.engine.begin() as conn:
            for i, (x, rewards) in enumerate(episodes):
                ret = float(rewards.sum())
                conn.execute(
                    insert(LABELS).values(
                        episode_id=f"{prefix}-{i}", model=model, model_version=1, source="api",
                        return_value=ret, steps=len(x), obs_dim=x.shape[1],
                        observations=encode_observations(x),
                        digest=content_digest(model, "api", ret, x), session_id=None,
                        created_at=time.time(),
                    )
                )  # fmt: skip

    def count(self, table: str = "episodes") -> int:
        chosen = {"episodes": EPISODES, "returns": RETURNS, "labels": LABELS}[table]
        with self.engine.connect() as conn:
            return int(conn.execute(select(func.count()).select_from(chosen)).scalar_one())


Episodes = list[tuple[np.ndarray, np.ndarray]]


@pytest.fixture
def label_store(tmp_path: Path) -> Iterator[LabelStore]:
    """An empty SQLite label database (every table created) in the test's folder."""
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    engine = make_engine(url)
    METADATA.create_all(engine)
    yield LabelStore(url, engine)
    engine.dispose()


@pytest.fixture
def any_label_store(label_url: str) -> Iterator[LabelStore]:
    """An empty label database of each kind (SQLite, and PostgreSQL where a server answers)."""
    engine = make_engine(label_url)
    METADATA.create_all(engine)
    yield LabelStore(label_url, engine)
    engine.dispose()


@pytest.fixture
def counting() -> Callable[..., Episodes]:
    """:func:`counting_episodes`: ``counting(n, rng, obs_dim=3, steps=(4, 12))``."""
    return counting_episodes


def flag_bags(n: int, seed: int, t_max: int = 12) -> Bags:
    """``n`` random bags of 3 to ``t_max`` steps of two features, whose reward is 1 on every
    step once the first feature has exceeded 0.7 (a history-dependent reward)."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(3, t_max + 1, n)
    x = np.zeros((n, t_max, 2), np.float32)
    rewards = np.zeros((n, t_max), np.float32)
    for i, t in enumerate(lengths):
        x[i, :t] = rng.random((t, 2))
        rewards[i, :t] = np.cumsum(x[i, :t, 0] > 0.7) > 0  # pays once a flag was seen
    return Bags(x, lengths.astype(np.int64), rewards.sum(1), rewards)
