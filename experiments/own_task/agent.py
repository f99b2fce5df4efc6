"""PPO agents on the lake (experiments/own_task/fetch.py), by the reward they learn from:

- ``oracle-h``: the true reward, observing ``[position ; h]`` with the true bit (the ceiling);
- ``oracle``: the true reward, observing the position only (what memory is worth);
- ``served``: the reward a Spectator server serves for ``--model`` (default ``lake-csc``),
  through ``spectator.client.sb3.VecRemoteReward``, observing ``[position ; h]`` with the
  model's LSTM hidden state ``h`` (the walkthrough's agent).

    python -m experiments.own_task.agent --reward served --seeds 5 [--url URL] [--version V]

Every agent is judged by the TRUE return (the oracle's, :func:`fetch_return` of its states),
over ``EVAL_EPISODES`` episodes, with sampled actions (the policy PPO trained) and greedily.
Each run writes ``<out>/<reward>/sNN/summary.json`` and ``agent.zip`` (the SB3 agent, not kept
in git); finished runs are skipped. A served run records the model version it learnt from.

Settings (one set for all three): SB3 PPO's defaults except 8 environments, ``n_steps=128``,
``batch_size=256`` and ``ent_coef=0.01``, 100,000 steps, one torch thread.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.own_task.fetch import BEST_RETURN, base_env, fetch_return, make_env

__all__ = ["EVAL_EPISODES", "REWARDS", "evaluate", "load_agent", "ppo_settings", "train_one"]

REWARDS = ("oracle-h", "oracle", "served")
EVAL_EPISODES = 50
EVAL_SEED = 50_000  # evaluation episodes reset with EVAL_SEED + 1000 * seed + i
DEFAULT_OUT = Path("runs/own_task/lake/rl")


def ppo_settings() -> dict[str, Any]:
    return dict(n_steps=128, batch_size=256, ent_coef=0.01, gamma=0.99)


def _eval_env(reward: str, model: str, url: str | None, version: int | None) -> Any:
    if reward == "served":
        from spectator.client import RemoteReward

        return RemoteReward(base_env(), model, url=url, version=version, observe="h")
    return make_env(append_hidden=reward == "oracle-h")


def evaluate(
    agent: Any,
    reward: str,
    seed: int,
    *,
    model: str = "lake-csc",
    url: str | None = None,
    version: int | None = None,
    episodes: int = EVAL_EPISODES,
    deterministic: bool = False,
) -> dict[str, Any]:
    """The agent's TRUE returns over ``episodes`` episodes (and their lengths)."""
    env = _eval_env(reward, model, url, version)
    returns, lengths = [], []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=EVAL_SEED + 1000 * seed + i)
            states, done = [], False
            while not done:
                states.append(np.asarray(obs, dtype=np.float32)[:2])
                action, _ = agent.predict(obs, deterministic=deterministic)
                obs, _, terminated, truncated, _ = env.step(int(action))
                done = terminated or truncated
            returns.append(fetch_return(np.stack(states)))
            lengths.append(len(states))
    finally:
        env.close()
    return {"mean_return": float(np.mean(returns)), "returns": returns, "lengths": lengths}


def _venv(reward: str, seed: int, model: str, url: str | None, version: int | None) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    if reward == "served":
        from spectator.client.sb3 import VecRemoteReward

        venv = make_vec_env(base_env, n_envs=8, seed=seed)
        return VecRemoteReward(venv, model, url=url, version=version, observe="h")
    return make_vec_env(lambda: make_env(append_hidden=reward == "oracle-h"), n_envs=8, seed=seed)


def train_one(
    reward: str,
    seed: int,
    steps: int,
    out: Path,
    *,
    model: str = "lake-csc",
    url: str | None = None,
    version: int | None = None,
) -> dict[str, Any]:
    """Trains one agent, saves it to ``out/agent.zip``, and returns its summary."""
    import torch
    from stable_baselines3 import PPO

    if reward not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}: one of {', '.join(REWARDS)}")
    from benchmarks.report import machine_line

    torch.set_num_threads(1)
    machine = machine_line()
    start = time.perf_counter()
    venv = _venv(reward, seed, model, url, version)
    served_version = getattr(getattr(venv, "served", None), "version", None)
    agent = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **ppo_settings())
    agent.learn(total_timesteps=steps)
    train_s = time.perf_counter() - start
    venv.close()
    out.mkdir(parents=True, exist_ok=True)
    agent.save(out / "agent.zip")
    kw: dict[str, Any] = dict(model=model, url=url, version=served_version)
    sampled = evaluate(agent, reward, seed, **kw)
    greedy = evaluate(agent, reward, seed, deterministic=True, **kw)
    return {
        "reward": reward,
        "seed": seed,
        "steps": steps,
        "settings": ppo_settings(),
        "model": model if reward == "served" else None,
        "model_version": served_version,
        "best_return": BEST_RETURN,
        "mean_return": sampled["mean_return"],
        "greedy_mean_return": greedy["mean_return"],
        "eval": sampled,
        "eval_greedy": greedy,
        "train_seconds": train_s,
        "env_steps_per_s": steps / train_s,
        "machine": machine,
    }


def load_agent(path: Path) -> Any:
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reward", choices=REWARDS, required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--model", default="lake-csc", help="served model (--reward served)")
    parser.add_argument("--version", type=int, help="its version (default: the newest)")
    parser.add_argument("--url", help="the server (default $SPECTATOR_URL, else 127.0.0.1:8000)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        folder = args.out / args.reward / f"s{seed:02d}"
        path = folder / "summary.json"
        if path.exists():
            print(f"skip {path} (finished)")
            continue
        summary = train_one(
            args.reward, seed, args.steps, folder, model=args.model, url=args.url,
            version=args.version,
        )  # fmt: skip
        path.write_text(json.dumps(summary, indent=1))
        print(
            f"{path}: true return {summary['mean_return']:.1f} sampled,"
            f" {summary['greedy_mean_return']:.1f} greedy ({summary['train_seconds']:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
