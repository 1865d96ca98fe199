"""The `roar` command's entry point: signal handlers first, then the CLI.

Importing the CLI takes most of a second idle and several under load (typer,
numpy, psycopg, alembic); a SIGTERM in that window must not kill the
process by default, so the handlers of :mod:`roar.shutdown` are installed
before anything else, by a module that imports nothing the interpreter has
not loaded already. Both the console script (``roar``) and ``python -m
roar`` come here first; what runs before is the interpreter's own start (and
the console script's ``import re``).
"""

from __future__ import annotations

from roar import shutdown


def main() -> None:
    shutdown.install()
    from roar.cli import main as cli

    cli()


if __name__ == "__main__":
    main()
