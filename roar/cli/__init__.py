"""The ``roar`` command line: one module per command group, loaded only when its command runs.

Every command builds one :class:`~roar.settings.Settings` from the
environment (``ROAR_*``) and passes it down; nothing below the CLI reads the
environment. The commands are listed in the order a new user meets them.

Why the indirection: importing every command module (numpy, psycopg,
alembic, pybullet, FastAPI) took 1.7 s idle and 5.5 s under load, and
``roar --help`` paid all of it. :class:`LazyGroup` imports a command's
module when that command is invoked (or its own ``--help`` is asked for), and
prints the top-level listing from :data:`COMMANDS`, whose one-line summaries
``tests/cli/test_cli.py`` keeps equal to the first line of each command's
docstring.
"""

from __future__ import annotations

import sys

from roar import shutdown

# `python -m roar.cli` imports this package before roar/cli/__main__.py can install the handlers, and the
# imports below take seconds under load: a SIGTERM then killed the process (-15). While -m locates its
# module, sys.argv[0] is "-m" (documented), so this is `python -m roar.cli`, and the handlers go in first.
if sys.argv[:1] == ["-m"] and "roar.cli" in sys.orig_argv:
    shutdown.install()

import importlib
import threading
from typing import Annotated, Any

import typer
from typer import _click as click  # typer vendors click: its groups take its own Context and HelpFormatter

from roar.cli.groups import FullHelpGroup

# name -> ("module:attribute", one-line summary); the attribute is a command function or a typer app
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "roar.cli.demo:demo_command",
        "Run the whole product once: database, knowledge, simulator, learning loop, planner with replacement.",
    ),
    "seed": ("roar.cli.data:seed_command", "Load the knowledge shipped in roar/data (idempotent)."),
    "plan": ("roar.cli.plan:plan_app", "Plan with ROAR's knowledge: the salad, replacing missing objects, or a tower."),
    "migrate": (
        "roar.cli.database:migrate_command",
        "Apply the database migrations (idempotent); with --check, only report.",
    ),
    "import": (
        "roar.cli.data:import_command",
        "Import a CSV/TSV file in one transaction: any bad row rejects the whole file.",
    ),
    "export": (
        "roar.cli.data:export_command",
        "Write a table or view to a CSV/TSV file with a header row (as roar_client sees it).",
    ),
    "status": ("roar.cli.data:status_command", "Observed, predicted and missing (NULL) cells per knowledge table."),
    "worker": (
        "roar.cli.worker:worker_command",
        "Run the learner: keep every NULL cell filled as observations arrive (JSON logs on stderr).",
    ),
    "suggest": (
        "roar.cli.data:suggest_command",
        "The untried cells the latest run is least sure about: what to try next.",
    ),
    "models": (
        "roar.cli.data:models_command",
        "The learner runs, newest first, with every candidate's scores and the one chosen.",
    ),
    "api": ("roar.cli.api:api_command", "Serve the REST API (FastAPI + uvicorn); OpenAPI docs at /docs."),
    "db": ("roar.cli.database:db_app", "Manage the embedded PostgreSQL server and connect to it."),
    "apikey": ("roar.cli.api:apikey_app", "Create, list and revoke API keys (writes through the REST API need one)."),
    "sim": (
        "roar.cli.sim:sim_app",
        "Simulate poke, push and stack interactions with pybullet (headless) and store them in ROAR.",
    ),
}
SERVICES = ("worker", "api")  # long-running: they stop on roar.shutdown.requested


def load_command(name: str) -> click.Command:
    """The click command of ``name`` from its module (imported now, not before)."""
    target, _ = COMMANDS[name]
    module, attribute = target.split(":")
    found: Any = getattr(importlib.import_module(module), attribute)
    if isinstance(found, typer.Typer):
        return typer.main.get_group(found)
    single = typer.Typer(rich_markup_mode=None)
    single.command(name)(found)
    return typer.main.get_command(single)


class LazyGroup(FullHelpGroup):
    """A group whose commands are imported when used; the listing comes from :data:`COMMANDS`."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        command = load_command(cmd_name)
        command.name = cmd_name
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        with formatter.section("Commands"):
            formatter.write_dl([(name, summary) for name, (_, summary) in COMMANDS.items()])


app = typer.Typer(
    cls=LazyGroup,
    rich_markup_mode=None,
    help=(
        "ROAR: a PostgreSQL database of objects, actions and roles that learns.\n\n"
        "With no ROAR_DATABASE_URL, ROAR runs its own embedded PostgreSQL in "
        "ROAR_DATA_DIR (default: your user data dir). Every command has --help."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"roar {version('roar')}")
        raise typer.Exit()


@app.callback()
def _start(
    ctx: typer.Context,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print ROAR's version and exit.")
    ] = False,
) -> None:
    if ctx.invoked_subcommand not in SERVICES and threading.current_thread() is threading.main_thread():
        shutdown.release()


def _user_error(exc: BaseException) -> int | None:
    """The exit code of an error whose message is for the user (no traceback), or None.

    The classes live in modules a command imports when it needs them; one
    that was never imported cannot have raised.
    """
    codes = (("roar.db.connect", "DatabaseUnavailable", 3), ("roar.db.embedded", "EmbeddedServerError", 1))
    for module, name, code in codes:
        loaded = sys.modules.get(module)
        if loaded is not None and isinstance(exc, getattr(loaded, name)):
            return code
    return None


def main() -> None:
    try:
        app()
    except Exception as exc:
        code = _user_error(exc)
        if code is None:
            raise
        from roar.cli.common import err

        err.print("[bold red]error:[/] ", end="", highlight=False)
        err.print(str(exc), markup=False, highlight=False)
        sys.exit(code)
