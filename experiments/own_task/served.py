"""The lake's served reward model, over HTTP: how well it scores held-out episodes, and the
agent's own episodes recorded and labelled later by id (the walkthrough's retraining loop).

    python -m experiments.own_task.served score [--version V] [--out FILE.json]
    python -m experiments.own_task.served agent-episodes --agent AGENT.zip [--episodes 300]
        [--version V] [--out FILE.json]

``score`` scores 1,000 held-out episodes of the scripted collector (``collect(1000, seed=999)``,
seeds no training label used) with ``POST /v1/rewards`` and compares the served per-step
rewards with the true ones: per-step MSE (pooled over steps), return MSE, and the per-step
MSE of the best memoryless predictor, E[r | square] computed on these very episodes' true
rewards (the best any function of the current square can do on them, so it is flattered).

``agent-episodes`` runs a trained agent (``experiments.own_task.agent``) through
``RemoteReward(record=True)``: the server keeps each episode when its session ends, and the
script then labels each by its ``episode_id`` with the true return (``client.label_episode``),
as a person labelling the agent's episodes afterwards would. The labels' source is
``agent``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from experiments.own_task.collect import collect
from experiments.own_task.fetch import base_env, fetch_return

__all__ = ["agent_episodes", "memoryless_mse", "score"]

HELD_OUT_SEED = 999


def memoryless_mse(observations: list[np.ndarray], rewards: list[np.ndarray]) -> float:
    """Per-step MSE of E[r | current square], fitted on the episodes it is scored on."""
    squares = np.concatenate([np.round(o[:, :2] * 3).astype(int) @ [4, 1] for o in observations])
    r = np.concatenate(rewards).astype(np.float64)
    mean = np.zeros(16)
    for s in np.unique(squares):
        mean[s] = r[squares == s].mean()
    return float(np.mean((mean[squares] - r) ** 2))


def _agent_episodes(labels: str, task: str) -> list[tuple[np.ndarray, float]]:
    """The agent's labelled episodes (source ``agent``) in the label store, with their labels."""
    from spectator.labelstore import make_reader_engine, read_task_labels

    engine = make_reader_engine(labels)
    try:
        return [
            (np.asarray(label.observations, np.float32), float(label.return_value))
            for label in read_task_labels(engine, task)
            if label.source == "agent"
        ]
    finally:
        engine.dispose()


def score(
    url: str | None,
    model: str,
    version: int | None,
    episodes: int = 1000,
    agent_labels: str | None = None,
) -> dict[str, Any]:
    """Scores the held-out scripted episodes (and, with ``agent_labels``, the agent's labelled
    episodes in that store) with the served model."""
    from spectator.client import RewardClient

    held = list(collect(episodes, seed=HELD_OUT_SEED))
    observations = [e.observations for e in held]
    rewards = [e.rewards for e in held]
    agent = _agent_episodes(agent_labels, model.rsplit("-", 1)[0]) if agent_labels else []
    with RewardClient(url, timeout=60) as client:
        scored = client.rewards(model, observations, version=version)
        on_agent = client.rewards(model, [o for o, _ in agent], version=version) if agent else None
    predicted = np.concatenate(scored.rewards).astype(np.float64)
    true = np.concatenate(rewards)
    returns = np.array([r.sum() for r in rewards])
    baseline = memoryless_mse(observations, rewards)
    reward_mse = float(np.mean((predicted - true) ** 2))
    extra: dict[str, Any] = {}
    if on_agent is not None:
        truth = np.array([r for _, r in agent])
        paid = on_agent.returns.astype(np.float64)
        extra = {
            "agent_episodes": len(agent),
            "agent_return_mse": float(np.mean((paid - truth) ** 2)),
            # episodes the model pays well although they earned nothing: reward hacks
            "agent_paid_for_nothing": int(np.sum((truth == 0) & (paid > 5))),
            "agent_off_by_more_than_5": int(np.sum(np.abs(paid - truth) > 5)),
        }
    return {
        "model": scored.model,
        "version": scored.version,
        "episodes": episodes,
        "steps": int(true.size),
        "reward_mse": reward_mse,
        "return_mse": float(np.mean((scored.returns.astype(np.float64) - returns) ** 2)),
        "return_variance": float(returns.var()),
        "memoryless_reward_mse": baseline,
        "ratio_to_memoryless": reward_mse / baseline,
        **extra,
    }


def agent_episodes(
    agent_path: Path, url: str | None, model: str, version: int | None, episodes: int, seed: int
) -> dict[str, Any]:
    from experiments.own_task.agent import load_agent
    from spectator.client import RemoteReward

    agent = load_agent(agent_path)
    env = RemoteReward(base_env(), model, url=url, version=version, observe="h", record=True)
    stored: list[tuple[str, float]] = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            states, done = [], False
            info: dict[str, Any] = {}
            while not done:
                states.append(np.asarray(obs, dtype=np.float32)[:2])
                action, _ = agent.predict(obs, deterministic=False)
                obs, _, terminated, truncated, info = env.step(int(action))
                done = terminated or truncated
            stored.append((info["spectator_episode_id"], fetch_return(np.stack(states))))
        for episode_id, ret in stored:  # later, by id, as a person would
            env.client.label_episode(episode_id, ret, source="agent")
    finally:
        env.close()
    returns = np.array([r for _, r in stored])
    return {
        "agent": str(agent_path),
        "model": model,
        "version": env.model_version,
        "episodes": len(stored),
        "labelled": len(stored),
        "true_return_mean": float(returns.mean()),
        "true_return_std": float(returns.std()),
        "episode_ids": [eid for eid, _ in stored][:5],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    for verb in ("score", "agent-episodes"):
        p = sub.add_parser(verb)
        p.add_argument("--url", help="the server (default $SPECTATOR_URL, else 127.0.0.1:8000)")
        p.add_argument("--model", default="lake-csc")
        p.add_argument("--version", type=int, help="default: the newest")
        p.add_argument("--out", type=Path, help="write the figures here (JSON)")
        p.add_argument("--episodes", type=int, default=1000 if verb == "score" else 300)
        if verb == "score":
            p.add_argument(
                "--agent-labels", help="also score the agent's labelled episodes in this store"
            )
        if verb == "agent-episodes":
            p.add_argument("--agent", type=Path, required=True, help="an agent.zip")
            p.add_argument("--seed", type=int, default=70_000, help="first reset seed")
    args = parser.parse_args(argv)
    if args.verb == "score":
        result = score(args.url, args.model, args.version, args.episodes, args.agent_labels)
    else:
        result = agent_episodes(
            args.agent, args.url, args.model, args.version, args.episodes, args.seed
        )
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
