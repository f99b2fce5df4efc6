"""``python -m spectator.cli``: the ``spectator`` command without its console script."""

from spectator.cli import main

main()
