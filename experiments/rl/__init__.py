"""The RL experiments of Early et al. 2022 (appendix F) on learnt and oracle rewards, with
the agents of stable-baselines3."""
