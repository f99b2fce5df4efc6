"""``python -m experiments.uncertainty``: the uncertainty study (``study.main``)."""

from __future__ import annotations

from experiments.uncertainty.study import main

main()
