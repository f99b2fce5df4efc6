"""Spectator's command line: one ``spectator`` program gathering the user verbs.

Each verb lives in its own module here and imports the package that does the work only
when it runs, so ``spectator --help`` stays fast and ``spectator serve`` loads no training
code.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
