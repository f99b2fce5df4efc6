"""Does an ensemble's spread mean something? The uncertainty study of issue 20.

- :mod:`experiments.uncertainty.study`: the per-task figures (``python -m
  experiments.uncertainty``, writing ``runs/uncertainty/<task>.json`` and ``summary.csv``);
- :mod:`experiments.uncertainty.report`: the figures and the page docs/guide/uncertainty.md
  (``python -m experiments.uncertainty.report``);
- :mod:`experiments.uncertainty.trajectories`: the out-of-distribution trajectories;
- :mod:`experiments.uncertainty.rl_episodes`: an oracle RL agent's late episodes;
- :mod:`experiments.uncertainty.stats`: Spearman's ρ and the AUROC on numpy ranks.
"""
