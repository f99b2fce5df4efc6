"""Dataset generation, batched MIL training, evaluation and RL experiments (needs torch)."""

from training.local_reward import LocalReward

__all__ = ["LocalReward"]
