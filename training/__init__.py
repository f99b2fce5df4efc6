"""Dataset generation, batched MIL training, evaluation and RL experiments (needs torch).

Holds :class:`LocalReward` (the in-process reward wrapper, :mod:`spectator.training.local_reward`),
imported on first use so that ``spectator train`` and the dataset tools do not load the
client and gymnasium wrappers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from spectator.training.local_reward import LocalReward

__all__ = ["LocalReward"]


def __getattr__(name: str) -> Any:
    if name == "LocalReward":
        from spectator.training.local_reward import LocalReward

        return LocalReward
    raise AttributeError(f"module 'training' has no attribute {name!r}")
