"""`roar worker`: the learning loop as a service."""

from __future__ import annotations

from typing import Annotated

import typer

from roar import shutdown
from roar.cli.common import ensure_migrated, load_settings


def worker_command(
    once: Annotated[bool, typer.Option("--once", help="Process what is pending, then exit.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug messages.")] = False,
) -> None:
    """Run the learner: keep every NULL cell filled as observations arrive (JSON logs on stderr).

    Listens on roar_change, re-reads the outbox on start, on reconnect and
    every ROAR_WORKER_POLL_INTERVAL seconds; SIGTERM/SIGINT stop it cleanly.
    """
    import logging

    from roar.worker.loop import Worker, setup_logging

    setup_logging(logging.DEBUG if verbose else logging.INFO)
    settings = load_settings()
    ensure_migrated(settings)
    raise typer.Exit(Worker(settings, once=once, stopping=shutdown.requested).run())
