"""Episodes of the lake (experiments/own_task/fetch.py) from a simple scripted policy, labelled
by the hidden reward and stored on a Spectator server through ``EpisodeRecorder``.

    python -m experiments.own_task.collect --episodes 1000 [--url URL] [--task lake] [--seed 0]

The policy knows the task (it is the person collecting data, not the agent): each episode
draws a plan and a noise level ``eps`` ~ U(0, 0.4) (each step a uniformly random action with
probability ``eps``, the plan's action otherwise):

- ``fetch`` (half the episodes): wait at home for 0 to 30 steps, walk the top row to the key,
  walk back and stay home; back on the top row whenever noise pushed it off;
- ``stay`` (a quarter): stay home, never fetching (on purpose: noise may still fetch);
- ``random`` (a quarter): uniformly random actions.

Waiting at home before the fetch and staying home without it are what teach a reward model
that home pays only after the key, not after some number of steps. Episodes end in a hole
(the lake's own termination) or at the 100-step limit. Without ``--url`` (or
``$SPECTATOR_URL``) the server is ``http://127.0.0.1:8000``.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from experiments.own_task.fetch import KEY, base_env, fetch_return, fetch_rewards

__all__ = ["Episode", "ScriptedPolicy", "collect", "run_episode"]

LEFT, DOWN, RIGHT, UP = 0, 1, 2, 3  # FrozenLake's actions
PLANS = ("fetch", "stay", "random")
PLAN_P = (0.5, 0.25, 0.25)


@dataclass(frozen=True)
class Episode:
    """One collected episode: states s_0 … s_{T-1} (T, 2) and their true rewards (T,)."""

    observations: NDArray[np.float32]
    rewards: NDArray[np.float64]
    plan: str

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())


class ScriptedPolicy:
    """The collector's policy for one episode (it remembers whether it has fetched)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.plan = str(rng.choice(PLANS, p=PLAN_P))
        self.eps = float(rng.uniform(0.0, 0.4))
        self.wait = int(rng.integers(0, 31))
        self.fetched = False

    def act(self, obs: NDArray[np.float32]) -> int:
        row, col = (round(float(v) * 3) for v in obs[:2])
        if (row, col) == KEY:
            self.fetched = True
        if self.plan == "random" or self.rng.random() < self.eps:
            return int(self.rng.integers(4))
        if row > 0:
            return UP  # back to the top row
        if self.plan == "fetch" and not self.fetched:
            if self.wait > 0:
                self.wait -= 1
                return LEFT  # waits at home (the wall)
            return RIGHT
        return LEFT  # home, and stay


def run_episode(env: object, policy: ScriptedPolicy, seed: int) -> Episode:
    """Runs one episode of ``env`` (the lake, or a wrapper of it) under ``policy``."""
    obs, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
    states = []
    done = False
    while not done:
        states.append(np.asarray(obs, dtype=np.float32)[:2])
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))  # type: ignore[attr-defined]
        done = terminated or truncated
    observations = np.stack(states)
    return Episode(observations, fetch_rewards(observations), policy.plan)


def collect(n: int, seed: int = 0) -> Iterator[Episode]:
    """``n`` episodes, offline (no server): the same policy and seeds as the CLI."""
    rng = np.random.default_rng(seed)
    env = base_env()
    for i in range(n):
        yield run_episode(env, ScriptedPolicy(rng), seed * 1_000_003 + i)


def main(argv: list[str] | None = None) -> None:
    from tqdm import tqdm

    from spectator.client import EpisodeRecorder

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--task", default="lake", help="the task's name on the server")
    parser.add_argument("--url", help="the server (default $SPECTATOR_URL, else 127.0.0.1:8000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--source", default="scripted", help="the labels' source")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    env = EpisodeRecorder(
        base_env(), args.task, url=args.url, label=fetch_return, source=args.source, flush_every=100
    )
    returns = []
    for i in tqdm(range(args.episodes), desc="episodes", unit="ep"):
        episode = run_episode(env, ScriptedPolicy(rng), args.seed * 1_000_003 + i)
        returns.append(episode.ret)
    env.close()
    r = np.array(returns)
    print(
        f"stored {len(env.episode_ids)} labelled episodes of task {args.task!r}"
        f" (return {r.mean():.1f} ± {r.std():.1f}, {np.mean(r > 0):.0%} earn something;"
        f" {len(env.rejected)} refused, {len(env.unsent)} unsent)"
    )
    if env.unsent or env.rejected:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
