"""The `roar` command's entry point: signal handlers first, then the CLI.

Importing the CLI takes most of a second (typer, numpy, psycopg, alembic);
a SIGTERM in that window must not kill the process by default, so the
handlers of :mod:`roar.shutdown` are installed before anything else.
"""

from __future__ import annotations

from roar import shutdown


def main() -> None:
    shutdown.install()
    from roar.cli import main as cli

    cli()


if __name__ == "__main__":
    main()
