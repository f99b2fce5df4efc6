"""RL experiments on learnt and oracle rewards (seed F), with stable-baselines3."""
