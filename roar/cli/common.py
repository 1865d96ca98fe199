"""What every ``roar`` command module shares: the consoles, settings and a clear failure."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from rich.console import Console

    from roar.settings import Settings


out: Console  # made on first use, by __getattr__ below
err: Console


def __getattr__(name: str) -> Any:
    """``out`` and ``err`` are rich Consoles made when first imported: rich costs a --help a tenth of a second.

    (PEP 562: a module attribute computed on first access, then stored like any other.)
    """
    if name not in ("out", "err"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return console(name)


def console(name: str) -> Console:
    """The console ``out`` or ``err``, made on first use."""
    if name not in globals():
        from rich.console import Console

        # No emoji codes: a file's `root:x:0` is not `root❌0`. Markup stays for ROAR's own words; text that
        # comes from a user (file contents, names, paths) is printed with markup off, or escaped with `shown`.
        globals()[name] = Console(stderr=name == "err", soft_wrap=True, emoji=False)
    return globals()[name]


def shown(text: object) -> str:
    """``text`` (a name, a path, a file's contents) escaped, to sit inside a message that has markup."""
    from rich.markup import escape

    return escape(str(text))


def load_settings() -> Settings:
    """The configuration from ROAR_*; a bad value is a usage error naming the variable, not a traceback."""
    from pydantic import ValidationError

    from roar.settings import Settings

    try:
        return Settings()
    except ValidationError as exc:
        problems = "; ".join(
            f"ROAR_{'_'.join(str(part) for part in error['loc'][:1]).upper()}: {error['msg']}" for error in exc.errors()
        )
        raise fail(f"invalid configuration: {problems}", 2) from exc


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print ``message`` as an error and return the Exit to raise (1: failed, 2: bad usage, 3: no database)."""
    from rich.text import Text

    console("err").print(Text.assemble(("error:", "bold red"), " ", message), highlight=False)  # never markup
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
        console("err").print(f"migrated the embedded database to revision {head}")
        return
    if current is None:
        raise fail("the database at ROAR_DATABASE_URL has no ROAR schema yet: run `roar migrate`")
    raise fail(f"the database schema is behind (revision {current}, ROAR needs {head}): run `roar migrate` first")
