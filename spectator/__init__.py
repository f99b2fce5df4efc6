"""Spectator: non-Markovian reward models learnt from trajectory labels, served over HTTP.

One namespace over the library's packages: :mod:`spectator.models` (the MIL reward models
and checkpoints), :mod:`spectator.tasks` (the built-in environments and their oracles),
:mod:`spectator.training` (datasets, training, retraining, the in-process reward),
:mod:`spectator.service` (the HTTP reward server), :mod:`spectator.client` (the httpx
client and gymnasium wrappers, no torch) and :mod:`spectator.cli` (the ``spectator``
command). This module imports none of them, so ``import spectator.client`` loads only the
client.
"""

__all__ = ["__version__"]

# The one version string: pyproject.toml reads it from here, and the packages re-export it.
__version__ = "0.1.0"
