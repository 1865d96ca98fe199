"""What every ``roar`` command module shares: the consoles, settings and a clear failure."""

from __future__ import annotations

import typer
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape
from rich.text import Text

from roar.settings import Settings

# No emoji codes: a file's `root:x:0` is not `root❌0`. Markup stays for ROAR's own words; text that comes from
# a user (file contents, names, paths) is printed with markup off, or escaped with `shown`.
out = Console(soft_wrap=True, emoji=False)
err = Console(stderr=True, soft_wrap=True, emoji=False)


def shown(text: object) -> str:
    """``text`` (a name, a path, a file's contents) escaped, to sit inside a message that has markup."""
    return escape(str(text))


def load_settings() -> Settings:
    """The configuration from ROAR_*; a bad value is a usage error naming the variable, not a traceback."""
    try:
        return Settings()
    except ValidationError as exc:
        problems = "; ".join(
            f"ROAR_{'_'.join(str(part) for part in error['loc'][:1]).upper()}: {error['msg']}" for error in exc.errors()
        )
        raise fail(f"invalid configuration: {problems}", 2) from exc


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print ``message`` as an error and return the Exit to raise (1: failed, 2: bad usage, 3: no database)."""
    err.print(Text.assemble(("error:", "bold red"), " ", message), highlight=False)  # the message is never markup
    return typer.Exit(code)


def ensure_migrated(settings: Settings) -> None:
    """Make sure the schema is current before a command uses the database.

    The embedded server is ROAR's own: it is migrated on demand, as it is
    started on demand, so `roar seed` works on a fresh machine. A server
    given by ROAR_DATABASE_URL is the user's: ROAR says what to run instead.
    """
    from roar.db import connect, migrate

    url = connect.owner_url(settings)
    current, head = migrate.current_revision(url), migrate.head_revision()
    if current == head:
        return
    if settings.embedded:
        migrate.upgrade(url)
        err.print(f"migrated the embedded database to revision {head}")
        return
    if current is None:
        raise fail("the database at ROAR_DATABASE_URL has no ROAR schema yet: run `roar migrate`")
    raise fail(f"the database schema is behind (revision {current}, ROAR needs {head}): run `roar migrate` first")
