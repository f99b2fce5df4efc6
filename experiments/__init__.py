"""The paper reproduction and the studies built on the library (not installed).

Result tables and their pages (:mod:`experiments.results_table`), the label-noise study,
the memoryless fit, the RL experiments and their analyses (:mod:`experiments.rl`), the
retraining demonstration and the sweep scripts (``experiments/scripts/``). Everything here
imports the library through ``spectator.*``; the library never imports this tree. Run its
programs from the repository root, e.g. ``python -m experiments.rl --help``.
"""
