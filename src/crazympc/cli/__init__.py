"""The ``crazympc`` command line (thin: it parses, calls the library and prints).

Every user error (bad option value, unknown key, unreadable file, unwritable output folder) ends in
one line on stderr and exit code 2, before any output file is written.
"""

from __future__ import annotations

import sys

# isort: off
# Each module registers its commands on import; the help lists them in this order.
from crazympc.cli import run, experiments, flight, tools, mcu  # noqa: F401

# isort: on
from crazympc.cli.app import app, err_console

__all__ = ["app", "main"]


def main() -> None:
    """Entry point of the ``crazympc`` console script."""
    try:
        app()
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
