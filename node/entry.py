"""The ``mrta`` console script: the typer app in :mod:`node.cli`, every command alike.

The processes the launcher starts skip it (``python -m node.proc``, argparse over the same
option table): 25 robot processes start at once on a small machine, and typer's import would
cost each of them about 40 ms."""

from __future__ import annotations


def main() -> None:
    from .cli import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
