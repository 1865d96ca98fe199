"""The ``roar`` command line: database, migrations, import/export, status and the demo.

Every command builds one :class:`~roar.settings.Settings` from the environment
(``ROAR_*``) and passes it down; nothing below the CLI reads the environment.
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from roar import shutdown
from roar.cli_demo import demo_command
from roar.cli_plan import plan_command
from roar.cli_sim import sim_app
from roar.clitools import ensure_migrated, err, fail, load_settings, out
from roar.db import catalog, embedded, migrate
from roar.db import connect as dbconnect
from roar.db.importer import TARGETS, ImportRejected, import_file
from roar.settings import Settings

app = typer.Typer(rich_markup_mode=None,
    help=(
        "ROAR: a PostgreSQL database of objects, actions and roles that learns.\n\n"
        "With no ROAR_DATABASE_URL, ROAR runs its own embedded PostgreSQL in "
        "ROAR_DATA_DIR (default: your user data dir)."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
db_app = typer.Typer(
    rich_markup_mode=None, help="Manage the embedded PostgreSQL server and connect to it.", no_args_is_help=True
)
app.add_typer(db_app, name="db")
app.add_typer(sim_app, name="sim")
app.command("plan")(plan_command)
app.command("demo")(demo_command)
SERVICES = ("worker", "api")  # long-running: they stop on roar.shutdown.requested


@app.callback()
def _start(ctx: typer.Context) -> None:
    if ctx.invoked_subcommand not in SERVICES and threading.current_thread() is threading.main_thread():
        shutdown.release()


RoleOption = Annotated[
    str,
    typer.Option(
        "--role",
        help="Account to use: client (roar_client, default), learner (roar_learner) or owner.",
    ),
]


def _role(role: str) -> dbconnect.Role:
    if role not in ("client", "learner", "owner"):
        raise fail(f"unknown role '{role}' (choose client, learner or owner)", 2)
    return role  # type: ignore[return-value]


# ------------------------------------------------------------------ roar db
@db_app.command("start")
def db_start() -> None:
    """Start the embedded PostgreSQL (or reuse the running one) and print its URL."""
    settings = load_settings()
    if not settings.embedded:
        raise fail("ROAR_DATABASE_URL is set: ROAR uses that server and never starts one", 2)
    url = embedded.start(settings)
    out.print(f"PostgreSQL running, data in {settings.pgdata}")
    out.print(url, highlight=False)


@db_app.command("stop")
def db_stop() -> None:
    """Stop the embedded PostgreSQL."""
    settings = load_settings()
    if not settings.embedded:
        raise fail("ROAR_DATABASE_URL is set: that server is not ROAR's to stop", 2)
    out.print("stopped" if embedded.stop(settings) else "not running")


@db_app.command("upgrade")
def db_upgrade() -> None:
    """Upgrade a data directory made by an older PostgreSQL major (an earlier ROAR) to the one ROAR runs."""
    settings = load_settings()
    if not settings.embedded:
        raise fail("ROAR_DATABASE_URL is set: upgrade that server with its own tools", 2)
    if embedded.major_of(settings) not in (None, embedded.POSTGRES_MAJOR):
        err.print(f"upgrading {settings.pgdata} with pg_upgrade (this takes a while) ...")
    old = embedded.upgrade(settings)
    if old is None:
        out.print(f"nothing to upgrade: {settings.pgdata} is PostgreSQL {embedded.POSTGRES_MAJOR} or does not exist")
        return
    out.print(f"upgraded {settings.pgdata} from PostgreSQL {old} to {embedded.POSTGRES_MAJOR}; "
              f"the old files are in {settings.pgdata}.old")  # fmt: skip


@db_app.command("status")
def db_status() -> None:
    """Say whether the database is running and whether its schema is current."""
    settings = load_settings()
    if settings.embedded:
        state = embedded.status(settings)
        if not state.running:
            out.print(f"embedded PostgreSQL: not running (data dir {state.pgdata})")
            raise typer.Exit(3)
        out.print(f"embedded PostgreSQL: running, pid {state.pid}, data dir {state.pgdata}")
    url = dbconnect.owner_url(settings)
    try:
        current, head = migrate.current_revision(url), migrate.head_revision()
    except Exception as exc:
        raise fail(f"cannot reach the database: {exc}", 3) from exc
    out.print(f"schema revision: {current or 'none'} (latest {head})")


@db_app.command("url")
def db_url(role: RoleOption = "client") -> None:
    """Print a libpq URL for psql, psycopg or any PostgreSQL client."""
    print(dbconnect.role_url(load_settings(), _role(role)))


@db_app.command("psql", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def db_psql(ctx: typer.Context, role: RoleOption = "client") -> None:
    """Open an interactive psql session; further arguments go to psql (e.g. `roar db psql -c 'SELECT 1'`)."""
    url = dbconnect.role_url(load_settings(), _role(role))
    psql = shutil.which("psql", path=str(embedded.bin_dir())) or shutil.which("psql")
    if psql is None:
        raise fail("psql not found")
    os.execv(psql, [psql, url, *ctx.args])


# ------------------------------------------------------------------ schema
@app.command("migrate")
def migrate_command(
    check: Annotated[bool, typer.Option("--check", help="Only check: exit 1 when the database is behind.")] = False,
) -> None:
    """Apply the database migrations (idempotent); with --check, only report."""
    url = dbconnect.owner_url(load_settings())
    current, head = migrate.current_revision(url), migrate.head_revision()
    if check:
        if current != head:
            raise fail(f"database is at revision {current or 'none'}, latest is {head}")
        out.print(f"database is current (revision {head})")
        return
    migrate.upgrade(url)
    out.print(f"database at revision {head}" + (" (was already)" if current == head else ""))


# ------------------------------------------------------------------ data
@app.command("import")
def import_command(
    file: Annotated[Path, typer.Argument(help="CSV or TSV file; the header names the columns. Or: domain.")],
    problem: Annotated[
        Path | None, typer.Argument(help="With `roar import domain`: a problem file in PKS notation.")
    ] = None,
    into: Annotated[str | None, typer.Option("--into", help=f"Target table: {', '.join(TARGETS)}.")] = None,
    source: Annotated[str, typer.Option("--source", help="Provenance: observed, mined, planner or sim.")] = "observed",
) -> None:
    """Import a CSV/TSV file in one transaction: any bad row rejects the whole file.

    An empty field is NULL (a cell for the learner to fill). Columns for
    action_object: action, role (or preposition), object, relation, confidence
    (or score), predicate. object_feature: object, feature, relation or value,
    confidence. interaction: action, object, other_object, effect, confidence,
    and any further numeric columns (kept in details).

    `roar import domain PROBLEM` instead stores a planning problem's affordance
    facts (K(cutWith(knife)), K(!cutObj(spoon)) ...) as observations with
    source 'planner', through the predicate mapping in roar.predicate.
    """
    settings = load_settings()
    if str(file) == "domain":
        return _import_domain(settings, problem)
    if problem is not None:
        raise fail(f"unexpected argument {problem} (did you mean `roar import domain {problem}`?)", 2)
    if into is None:
        raise fail("--into is required: action_object, object_feature or interaction", 2)
    if into not in TARGETS:
        raise fail(f"unknown table '{into}' (choose {', '.join(TARGETS)})", 2)
    if not file.is_file():
        raise fail(f"no such file: {file}", 2)
    ensure_migrated(settings)
    size = file.stat().st_size
    with (
        dbconnect.connect(settings, "client") as conn,
        Progress(
            TextColumn("importing"),
            BarColumn(),
            DownloadColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=True,
            disable=size < 1_000_000,
        ) as bar,
    ):
        task = bar.add_task("import", total=size)
        try:
            result = import_file(conn, file, into, source, lambda done: bar.update(task, completed=done))
        except ImportRejected as exc:
            raise fail(str(exc)) from exc
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
    out.print(f"imported {result.rows} rows into {result.table}")


def _import_domain(settings: Settings, problem: Path | None) -> None:
    from roar.db.seed import import_planner_facts
    from roar.planning.language import PlanningSyntaxError, load_problem

    if problem is None:
        raise fail("usage: roar import domain PROBLEM_FILE", 2)
    if not problem.is_file():
        raise fail(f"no such file: {problem}", 2)
    try:
        task = load_problem(problem)
    except PlanningSyntaxError as exc:
        raise fail(str(exc), 2) from exc
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        try:
            result = import_planner_facts(conn, task.name, task.init)
        except (ImportRejected, ValueError) as exc:
            raise fail(str(exc)) from exc
    out.print(f"imported {result.rows} affordance facts of {task.name} into {result.table} (source planner)")


@app.command("export")
def export_command(
    table: Annotated[str, typer.Option("--table", help="Table or view, e.g. affordance or roar.interaction.")],
    file: Annotated[Path, typer.Argument(help="Output file (.tsv for tab-separated, else CSV).")],
) -> None:
    """Write a table or view to a CSV/TSV file with a header row."""
    with dbconnect.connect(load_settings(), "client") as conn:
        try:
            rows = catalog.export_table(conn, table, file)
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
    out.print(f"exported {rows} rows to {file}")


@app.command("status")
def status_command() -> None:
    """Counts of observed, predicted and missing (NULL) cells per knowledge table."""
    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        counts = catalog.table_counts(conn)
        fresh = {r[0]: r[1:] for r in catalog.freshness(conn)}
    table = Table("table", "observed", "predicted", "missing", "pending changes", "last run")
    for row in counts:
        pending, last = fresh.get(row.table, (0, None))
        table.add_row(
            row.table,
            str(row.observed),
            str(row.predicted),
            str(row.missing),
            str(pending),
            str(last) if last else "never",
        )
    for name, (pending, last) in fresh.items():
        if name not in {r.table for r in counts}:
            table.add_row(name + " (watched)", "", "", "", str(pending), str(last) if last else "never")
    out.print(table)


@app.command("worker")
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


@app.command("suggest")
def suggest_command(
    table: Annotated[str, typer.Option("--table", help="e.g. roar.interaction or public.object_object_feature")],
    n: Annotated[int, typer.Option("-n", help="How many suggestions.", min=1)] = 10,
) -> None:
    """The untried cells the latest run is least sure about: what to try next."""
    settings = load_settings()
    ensure_migrated(settings)
    name = table if "." in table else f"roar.{table}"
    with dbconnect.connect(settings, "client") as conn:
        if not catalog.is_learned(conn, name):
            raise fail(f"ROAR does not learn {name} (see SELECT table_name FROM roar.refit_job)", 2)
        rows = catalog.suggestions_of(conn, name, n)
    if not rows:
        out.print(f"no suggestions for {name} yet: has the worker run?")
        return
    view = Table("rank", "cell", "predicted", "confidence", title=f"least certain untried cells of {name}")
    for rank, cell, predicted, confidence in rows:
        view.add_row(str(rank), ", ".join(f"{k}={v}" for k, v in cell.items()), str(predicted), f"{confidence:.2f}")
    out.print(view)


@app.command("models")
def models_command(
    table: Annotated[str | None, typer.Option("--table", help="Only this table, e.g. roar.interaction.")] = None,
    limit: Annotated[int, typer.Option("-n", min=1, help="How many runs, newest first.")] = 3,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Also draw the newest run's reliability diagram into this PNG.")
    ] = None,
) -> None:
    """The learner runs, newest first: every candidate's cross-validated accuracy, log loss and calibration
    error, and the one chosen (marked). The same records as GET /v1/models."""
    from roar.reports import model_selection_tables, reliability_diagram

    settings = load_settings()
    ensure_migrated(settings)
    name = None if table is None else table if "." in table else f"roar.{table}"
    with dbconnect.connect(settings, "client") as conn:
        if name is not None and not catalog.is_learned(conn, name):
            raise fail(f"ROAR does not learn {name} (see SELECT table_name FROM roar.refit_job)", 2)
        runs = catalog.recent_runs(conn, name, limit)
    if not runs:
        out.print("no learner run yet: run `roar worker --once`")
        return
    for run, run_table, learner, status, finished, rows, cells, metrics in runs:
        when = f"{finished:%Y-%m-%d %H:%M:%S}" if finished else "-"
        out.print(f"[bold]run {run}[/] {run_table}: {status}, {learner}, {rows or 0} cells trained on, "
                  f"{cells or 0} predicted, {when}", highlight=False)  # fmt: skip
        for view in model_selection_tables(metrics):
            out.print(view)
    if plot is not None:
        drawn = next((r for r in runs if reliability_diagram(r[7], plot, f"run {r[0]} ({r[1]})")), None)
        if drawn is None:
            raise fail("none of these runs recorded reliability bins (tables too small to cross-validate?)")
        out.print(f"reliability diagram of run {drawn[0]} written to {plot}")


@app.command("seed")
def seed_command() -> None:
    """Load the knowledge shipped in roar/data: Table 3.1, the web-mined sample, the salad's predicates,
    the salad recipe's affordance facts and common-sense negatives (idempotent).

    Afterwards `roar plan salad` plans Figure 3.7, and `roar worker --once` fills the NULL cells.
    """
    from roar.seeding import load_shipped_knowledge

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        for result in load_shipped_knowledge(conn):
            out.print(f"imported {result.rows} rows into {result.table}")


# ------------------------------------------------------------------ HTTP
apikey_app = typer.Typer(
    rich_markup_mode=None, help="Create, list and revoke API keys (writes through the REST API need one)."
)
app.add_typer(apikey_app, name="apikey")


@app.command("api")
def api_command(
    host: Annotated[str | None, typer.Option("--host", help="Listen address (default ROAR_API_HOST).")] = None,
    port: Annotated[int | None, typer.Option("--port", help="Port (default ROAR_API_PORT, 8000).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Processes (ROAR_API_WORKERS).")] = None,
) -> None:
    """Serve the REST API (FastAPI + uvicorn); OpenAPI docs at /docs.

    With several workers on Linux, each process has its own listening socket
    (SO_REUSEPORT), so the kernel spreads connections evenly over them.
    """
    from roar.api import workers as api_workers

    settings = load_settings()
    ensure_migrated(settings)
    host, port = host or settings.api_host, port or settings.api_port
    if shutdown.requested.is_set():
        return  # stopped while starting
    out.print(f"ROAR API on http://{host}:{port}/v1  (docs: http://{host}:{port}/docs)")
    try:
        api_workers.serve(host, port, workers or settings.api_workers, access_log=settings.api_access_log)
    except OSError as exc:
        raise fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}", 1) from exc
    except ValueError as exc:
        raise fail(str(exc), 2) from exc


@apikey_app.command("create")
def apikey_create(name: Annotated[str, typer.Option("--name", help="Who or what the key is for.")]) -> None:
    """Create a key; it is printed once, as the last line, and stored only as a digest."""
    from roar.db import apikeys

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "owner") as conn:
        try:
            key = apikeys.create(conn, name)
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
    err.print(f"created API key for '{name}'; send it as the X-API-Key header. It is not shown again:")
    print(key)


@apikey_app.command("list")
def apikey_list() -> None:
    """List keys (id, name, created, revoked); secrets are never shown."""
    from roar.db import apikeys

    settings = load_settings()
    with dbconnect.connect(settings, "owner") as conn:
        keys = apikeys.list_keys(conn)
    view = Table("id", "name", "created", "revoked", title="API keys")
    for key in keys:
        view.add_row(key.id, key.name, f"{key.created_at:%Y-%m-%d %H:%M}", f"{key.revoked_at or ''}")
    out.print(view)


@apikey_app.command("revoke")
def apikey_revoke(key_id: Annotated[str, typer.Argument(help="The key's id (the 12 hex digits after roar_).")]) -> None:
    """Revoke a key: requests with it get 403 from now on."""
    from roar.db import apikeys

    settings = load_settings()
    with dbconnect.connect(settings, "owner") as conn:
        if not apikeys.revoke(conn, key_id):
            raise fail(f"no live key with id '{key_id}'", 2)
    out.print(f"revoked {key_id}")


def main() -> None:
    try:
        app()
    except dbconnect.DatabaseUnavailable as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(3)
    except embedded.EmbeddedServerError as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    from roar.__main__ import main as entry

    entry()
