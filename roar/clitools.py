"""What every ``roar`` command module shares: the consoles, settings and a clear failure."""

from __future__ import annotations

import typer
from rich.console import Console

from roar.settings import Settings

out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)


def load_settings() -> Settings:
    return Settings()


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print ``message`` as an error and return the Exit to raise (1: failed, 2: bad usage, 3: no database)."""
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    return typer.Exit(code)
