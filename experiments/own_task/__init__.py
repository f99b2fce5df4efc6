"""Own task: CartPole-v1 with a history-dependent reward ("left, then right"), its scripted
label-collection policy, and the stable-baselines3 baselines a learnt reward is compared with."""
