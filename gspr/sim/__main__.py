"""``python -m gspr.sim --out DIR ...``: the ``gspr sim`` command run standalone."""

from gspr.sim.cli import main

main()
