"""RL baselines on CartPole "left, then right": SB3 agents on the TRUE reward, with and without
the true hidden bit appended to the observation.

These are the two oracle baselines a learnt reward is compared with (as in Early et al. 2022,
appendix F: "oracle" sees ``[s ; h]``, "oracle without hidden state" sees ``s``). Each run trains
one agent, evaluates the final agent over ``EVAL_EPISODES`` episodes by the true (oracle)
reward, and writes ``<out>/<variant>/sNN/summary.json``; finished runs are skipped.

    python -m experiments.own_task.baselines --algo ppo --hidden yes --seeds 3 --steps 100000

Hyperparameters: rl-baselines3-zoo's tuned ``CartPole-v1`` settings (hyperparams/ppo.yml and
dqn.yml), except ``gamma = 0.99`` for both (the zoo's PPO uses 0.98: the bonus arrives tens of steps
after the agent turns left) and PPO's ``ent_coef = 0.01`` (zoo: 0), to keep exploring once
balancing is learnt, with constant learning rate 1e-3 and clip range 0.2 (zoo: linear decays
from these; with the decays, seed 0 at 150k steps learnt only to balance). With constants,
training is unstable (a probe's training return rose to 506 at 75k steps, then fell to 36 by
100k) and finding the bonus depends on the seed: of 3 seeds with the hidden bit, one learnt
the task (greedy return 855), two only balance (500). Finding the bonus is the hard part.
The final agent is evaluated both with sampled actions (the policy PPO trained, the headline
``final_mean_return``) and greedily (``greedy_mean_return``); the two can differ widely (the
seed that learnt the task: 526 sampled, 855 greedy). The DQN settings are wired but were not
run in the first study (timebox).
Training uses one torch thread and, for PPO, 8 environments stepped in one process.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.own_task.env import make_env

__all__ = ["EVAL_EPISODES", "evaluate", "train_one", "variant_name"]

EVAL_EPISODES = 20
EVAL_SEED = 10_000  # evaluation episodes use reset seeds EVAL_SEED + seed * 100 + i


def ppo_settings() -> dict[str, Any]:
    """rl-baselines3-zoo hyperparams/ppo.yml, CartPole-v1 (see the module docstring)."""
    return dict(
        n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.99, n_epochs=20,
        ent_coef=0.01, learning_rate=1e-3, clip_range=0.2,
    )  # fmt: skip


def dqn_settings() -> dict[str, Any]:
    """rl-baselines3-zoo hyperparams/dqn.yml, CartPole-v1."""
    return dict(
        learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
        gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
        exploration_fraction=0.16, exploration_final_eps=0.04, net_arch=[256, 256],
    )  # fmt: skip


def variant_name(algo: str, hidden: bool, steps: int, tag: str = "") -> str:
    return f"{algo}_{'hidden' if hidden else 'nohidden'}_{steps // 1000}k{tag}"


def evaluate(
    model: Any,
    hidden: bool,
    seed: int,
    episodes: int = EVAL_EPISODES,
    oracle_kwargs: dict[str, float] | None = None,
    deterministic: bool = False,
) -> dict[str, Any]:
    """Returns by the true reward (sampled or greedy actions); lengths and the bonus earned."""
    env = make_env(append_hidden=hidden, **(oracle_kwargs or {}))
    returns, lengths = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + seed * 100 + i)
        total, t, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total, t, done = total + float(reward), t + 1, terminated or truncated
        returns.append(total)
        lengths.append(t)
    bonus = np.array(returns) - np.array(lengths)  # ALIVE = 1
    return {
        "mean_return": float(np.mean(returns)),
        "returns": returns,
        "lengths": lengths,
        "bonus_fraction": float((bonus > 0).mean()),
    }


def train_one(
    algo: str,
    hidden: bool,
    seed: int,
    steps: int,
    oracle_kwargs: dict[str, float] | None = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Trains and evaluates one agent; returns the summary (not yet written).

    ``oracle_kwargs`` change the reward's thresholds or bonus (:func:`make_env`), ``overrides``
    the SB3 settings."""
    oracle_kwargs = oracle_kwargs or {}
    import torch
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    start = time.perf_counter()
    if algo == "ppo":
        settings = {**ppo_settings(), **(overrides or {})}
        kw = dict(settings)
        n_envs = kw.pop("n_envs")
        venv = make_vec_env(
            lambda: make_env(append_hidden=hidden, **oracle_kwargs), n_envs=n_envs, seed=seed
        )
        model: Any = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kw)
    elif algo == "dqn":
        settings = {**dqn_settings(), **(overrides or {})}
        kw = dict(settings)
        policy_kwargs = {"net_arch": kw.pop("net_arch")}
        env = make_env(append_hidden=hidden, **oracle_kwargs)
        env.reset(seed=seed)
        model = DQN(
            "MlpPolicy", env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **kw
        )
    else:
        raise ValueError(f"unknown algo {algo!r}: dqn or ppo")
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - start
    result = evaluate(model, hidden, seed, oracle_kwargs=oracle_kwargs)
    greedy = evaluate(model, hidden, seed, oracle_kwargs=oracle_kwargs, deterministic=True)
    return {
        "algo": algo,
        "hidden": hidden,
        "seed": seed,
        "steps": steps,
        "settings": settings,
        "oracle": oracle_kwargs,
        "final_mean_return": result["mean_return"],
        "eval": result,
        "greedy_mean_return": greedy["mean_return"],
        "eval_greedy": greedy,
        "train_seconds": train_s,
        "seconds": time.perf_counter() - start,
    }


def _sem(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _table(out: Path) -> str:
    lines = [
        f"{'variant':<24} {'n':>2} {'return':>7} {'± SEM':>6} {'greedy':>7} {'± SEM':>6}"
        f" {'bonus ep.':>9} {'s/run':>6}"
    ]
    for vdir in sorted(p for p in out.iterdir() if p.is_dir()):
        runs = [json.loads(f.read_text()) for f in sorted(vdir.glob("s*/summary.json"))]
        if not runs:
            continue
        r = np.array([s["final_mean_return"] for s in runs])
        g = np.array([s.get("greedy_mean_return", np.nan) for s in runs])
        bonus = np.mean([s["eval"]["bonus_fraction"] for s in runs])
        secs = np.mean([s["seconds"] for s in runs])
        lines.append(
            f"{vdir.name:<24} {len(r):>2} {r.mean():>7.1f} {_sem(r):>6.1f} {g.mean():>7.1f}"
            f" {_sem(g):>6.1f} {bonus:>9.2f} {secs:>6.0f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", choices=("dqn", "ppo"), default="ppo")
    parser.add_argument("--hidden", choices=("yes", "no"), default="yes")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=Path("runs/own_task"))
    parser.add_argument("--left", type=float, help="the reward's LEFT threshold (env.py)")
    parser.add_argument("--right", type=float, help="the reward's RIGHT threshold (env.py)")
    parser.add_argument("--bonus", type=float, help="the reward's BONUS (env.py)")
    parser.add_argument("--ent-coef", type=float, help="PPO's entropy coefficient")
    args = parser.parse_args(argv)
    hidden = args.hidden == "yes"
    oracle_kwargs = {k: getattr(args, k) for k in ("left", "right", "bonus")}
    oracle_kwargs = {k: v for k, v in oracle_kwargs.items() if v is not None}
    overrides = {} if args.ent_coef is None else {"ent_coef": args.ent_coef}
    tag = "".join(f"_{k}{v:g}" for k, v in {**oracle_kwargs, **overrides}.items())
    vdir = args.out / variant_name(args.algo, hidden, args.steps, tag)
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        path = vdir / f"s{seed:02d}" / "summary.json"
        if path.exists():
            print(f"skip {path} (finished)")
            continue
        summary = train_one(args.algo, hidden, seed, args.steps, oracle_kwargs, overrides)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
        print(
            f"{path}: mean return {summary['final_mean_return']:.1f} ({summary['seconds']:.0f} s)",
            flush=True,
        )
    print(_table(args.out))


if __name__ == "__main__":
    main()
