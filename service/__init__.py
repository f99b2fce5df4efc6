"""The reward service: a FastAPI app serving reward-model checkpoints with per-episode state."""
