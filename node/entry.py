"""The ``mrta`` console script: process entry points go straight to :mod:`node.proc`
(no typer import), everything else to the typer app in :mod:`node.cli`."""

from __future__ import annotations

import sys


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in ("node", "record", "router"):
        from .proc import main as proc_main

        sys.exit(proc_main(sys.argv[1:]))
    from .cli import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
