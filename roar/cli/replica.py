"""`roar db replica ...`: local hot standbys of the embedded PostgreSQL, for read replicas in development and tests."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated

import typer
from rich.table import Table

from roar.cli.common import err, fail, load_settings, out
from roar.cli.groups import FullHelpGroup
from roar.db import standby

replica_app = typer.Typer(
    cls=FullHelpGroup,
    rich_markup_mode=None,
    no_args_is_help=True,
    help=(
        "Local hot standbys of the embedded PostgreSQL (streaming replication), to try read replicas.\n\n"
        "`start` copies the running primary with the wheel's pg_basebackup -R and starts the copy as a standby "
        "that replays the primary's WAL; it prints the URL to put in ROAR_READ_URLS, so that `roar api` sends its "
        "read-only endpoints there (docs/api.md says which). A standby's data is in ROAR_DATA_DIR/replicas/NAME; "
        "it keeps running after the command exits, like the primary. A stopped standby keeps a replication slot "
        "on the primary, which holds the WAL it has not received yet: `remove` frees it."
    ),
)

Name = Annotated[str, typer.Option("--name", help="The standby's name (lower-case letters, digits, underscores).")]


def _settings():
    settings = load_settings()
    if not settings.embedded:
        raise fail(
            "ROAR_DATABASE_URL is set: make standbys of that server with its own tools (pg_basebackup -R) and list "
            "their URLs in ROAR_READ_URLS",
            2,
        )
    return settings


def _failing(exc: standby.StandbyError) -> typer.Exit:
    return fail(str(exc), 3 if isinstance(exc, standby.PrimaryNotRunning) else 1)


@replica_app.command("start")
def replica_start(
    name: Name,
    delay: Annotated[
        float | None,
        typer.Option(
            "--delay",
            min=0,
            max=86_400,
            help=(
                "Apply each commit only this many seconds after the primary made it (recovery_min_apply_delay): "
                "a standby that lags on purpose, to see stale reads. 0 removes it; omitted: keep what it has."
            ),
        ),
    ] = None,
) -> None:
    """Make a standby of the running primary (or start a stopped one) and print its URL, as the last line."""
    settings = _settings()
    existed = (standby.root(settings) / name / "PG_VERSION").exists()
    try:
        made = standby.start(settings, name, delay)
    except standby.StandbyError as exc:
        raise _failing(exc) from exc
    how = "started again" if existed else "made from a base backup of the primary"
    lag = f", replaying {made.delay_ms / 1000:g} s behind the primary" if made.delay_ms else ""
    err.print(f"standby '{name}' {how}, running{lag}; data in {made.pgdata}")
    err.print("put its URL in ROAR_READ_URLS (comma-separated for several) for `roar api`:")
    print(made.url(settings))


@replica_app.command("stop")
def replica_stop(name: Name) -> None:
    """Stop a standby; its data stay (start it again to catch up), and so does its slot on the primary."""
    settings = _settings()
    try:
        stopped = standby.stop(settings, name)
    except standby.StandbyError as exc:
        raise _failing(exc) from exc
    out.print(f"standby '{name}' stopped" if stopped else f"standby '{name}' was not running")


@replica_app.command("promote")
def replica_promote(name: Name) -> None:
    """Promote a standby to a primary of its own (a failover drill): it stops following, and `roar api` stops
    reading from it."""
    settings = _settings()
    try:
        dropped = standby.promote(settings, name)
    except standby.StandbyError as exc:
        raise _failing(exc) from exc
    out.print(f"'{name}' promoted: it is a primary of its own now and no longer follows this one")
    if not dropped:
        err.print(f"its slot {standby.slot_name(name)} is still on the primary; `roar db replica remove` drops it")


@replica_app.command("remove")
def replica_remove(name: Name) -> None:
    """Stop a standby, delete its data and drop its slot on the primary."""
    settings = _settings()
    try:
        dropped = standby.remove(settings, name)
    except standby.StandbyError as exc:
        raise _failing(exc) from exc
    out.print(f"standby '{name}' removed")
    if not dropped:
        err.print(
            f"the primary is not running, so its slot {standby.slot_name(name)} stays; `roar db replica list` shows "
            "it, and `roar db replica start` with that name replaces it"
        )


def _lag(behind: int | None, lag: timedelta | None) -> str:
    if behind is None:
        return "-"
    if behind == 0:
        return "caught up"
    seconds = f", {lag.total_seconds():.3f} s" if lag is not None else ""
    return f"{behind:,} bytes{seconds}"


@replica_app.command("list")
def replica_list() -> None:
    """Each standby: running or not, its URL, its replay delay and how far behind the primary it is."""
    settings = _settings()
    found = standby.report(settings)
    if not found.standbys:
        out.print(f"no standbys in {standby.root(settings)}; make one with `roar db replica start --name r1`")
    else:
        table = Table("name", "state", "replay delay", "behind the primary")
        for s, sender in found.standbys:
            if s.promoted:
                state = "promoted (not a standby)" + ("" if s.running else ", stopped")
            elif not s.running:
                state = "stopped"
            else:
                state = "running" + (f", {sender.state}" if sender else ", not connected to the primary")
            behind = _lag(sender.behind_bytes, sender.replay_lag) if sender else "-"
            table.add_row(s.name, state, f"{s.delay_ms / 1000:g} s" if s.delay_ms else "-", behind)
        out.print(table)
        for s, _ in found.standbys:  # whole lines, not table cells, so that they can be copied
            out.print(f"{s.name}: {s.url(settings) or '(not running: no URL)'}", highlight=False)
    if not found.primary_running:
        err.print("the primary is not running: lag unknown (`roar db start`)")
    for slot in found.orphan_slots:
        err.print(f"slot {slot} on the primary has no standby folder; drop it with "
                  f"SELECT pg_drop_replication_slot('{slot}')")  # fmt: skip
