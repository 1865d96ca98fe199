"""The ``roar`` command line: one module per command group, wired here.

Every command builds one :class:`~roar.settings.Settings` from the
environment (``ROAR_*``) and passes it down; nothing below the CLI reads the
environment. The commands are listed in the order a new user meets them.
"""

from __future__ import annotations

import sys
import threading

import typer

from roar import shutdown
from roar.cli import api, data, database, demo, plan, sim, worker
from roar.cli.common import err
from roar.db import connect as dbconnect
from roar.db import embedded

app = typer.Typer(
    rich_markup_mode=None,
    help=(
        "ROAR: a PostgreSQL database of objects, actions and roles that learns.\n\n"
        "With no ROAR_DATABASE_URL, ROAR runs its own embedded PostgreSQL in "
        "ROAR_DATA_DIR (default: your user data dir)."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
SERVICES = ("worker", "api")  # long-running: they stop on roar.shutdown.requested

app.command("demo")(demo.demo_command)
app.command("seed")(data.seed_command)
app.command("plan")(plan.plan_command)
app.command("migrate")(database.migrate_command)
app.command("import")(data.import_command)
app.command("export")(data.export_command)
app.command("status")(data.status_command)
app.command("worker")(worker.worker_command)
app.command("suggest")(data.suggest_command)
app.command("models")(data.models_command)
app.command("api")(api.api_command)
app.add_typer(database.db_app, name="db")
app.add_typer(api.apikey_app, name="apikey")
app.add_typer(sim.sim_app, name="sim")


@app.callback()
def _start(ctx: typer.Context) -> None:
    if ctx.invoked_subcommand not in SERVICES and threading.current_thread() is threading.main_thread():
        shutdown.release()


def main() -> None:
    try:
        app()
    except dbconnect.DatabaseUnavailable as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(3)
    except embedded.EmbeddedServerError as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(1)
