"""How few labels? The label-efficiency study of issue 21.

- :mod:`experiments.label_efficiency.study`: one run (a task, a label kind, random or queried
  labels, a seed) over the budgets of labels (``python -m experiments.label_efficiency run``);
- :mod:`experiments.label_efficiency.labellers`: the noisy oracle labellers;
- :mod:`experiments.label_efficiency.variants`: other rules for picking return labels, tried
  beside the served one (``python -m experiments.label_efficiency variant``);
- :mod:`experiments.label_efficiency.where`: where a model from few labels goes wrong, its
  per-step error by kind of step (``python -m experiments.label_efficiency where``);
- :mod:`experiments.label_efficiency.recheck`: how many wrong labels a ranking by residual
  puts first (``python -m experiments.label_efficiency recheck``);
- :mod:`experiments.label_efficiency.report`: the page docs/guide/label-efficiency.md and its
  plots (``python -m experiments.label_efficiency report``).

``experiments/scripts/label_efficiency.sh`` runs the whole study, two runs at a time,
resumable; ``experiments/scripts/label_efficiency_variants.sh`` the other rules;
``experiments/scripts/label_efficiency_noise.sh`` the noiseless, suspect-label, step-by-step and
re-check runs.
"""
