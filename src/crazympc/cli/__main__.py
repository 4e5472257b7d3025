"""``python -m crazympc.cli``."""

from crazympc.cli import main

main()
