"""Dataset generation, batched MIL training, evaluation and RL experiments (needs torch)."""
