"""Runs the small flash loop against a given server until it is killed (the resume test)."""

from __future__ import annotations

import sys
from pathlib import Path

from loop_helpers import FlashEnv, flash_return, small_config

from spectator.training.online import OnlineLoop, OracleLabeller

if __name__ == "__main__":
    directory, url, models, labels = sys.argv[1:5]
    config = small_config(
        Path(directory), server=url, models_dir=Path(models), label_store=labels,
        env_steps=1_000_000, sync_retrain=False,
    )  # fmt: skip
    OnlineLoop(config, labeller=OracleLabeller(flash_return), env_fn=FlashEnv, echo=None).run()
