"""`roar db ...` and `roar migrate`: the embedded PostgreSQL, connecting to it, and the schema."""

from __future__ import annotations

import os
import shutil
from typing import Annotated

import psycopg
import typer

from roar.cli.cluster import cluster_app
from roar.cli.common import ensure_migrated, err, fail, load_settings, out
from roar.cli.groups import FullHelpGroup
from roar.cli.replica import replica_app
from roar.db import connect as dbconnect
from roar.db import distribution, embedded, migrate

db_app = typer.Typer(
    cls=FullHelpGroup,
    rich_markup_mode=None,
    help="Manage the embedded PostgreSQL server and connect to it.",
    no_args_is_help=True,
)

db_app.add_typer(replica_app, name="replica")
db_app.add_typer(cluster_app, name="cluster")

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


@db_app.command("start")
def db_start() -> None:
    """Start the embedded PostgreSQL (or reuse the running one) and print its superuser URL."""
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
    cut = embedded.open_connections(settings)
    stopped = embedded.stop(settings)
    out.print("stopped" if stopped else "not running")
    if stopped and cut:
        roles = ", ".join(f"{role} ×{n}" for role, n in cut.items())
        err.print(f"note: {sum(cut.values())} connection(s) were open ({roles}): a running `roar api` or "
                  "`roar worker` loses the database until `roar db start`", highlight=False)  # fmt: skip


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
            major = embedded.major_of(settings)
            if major is not None and major != embedded.POSTGRES_MAJOR:
                out.print(
                    f"embedded PostgreSQL: not running; the data dir {state.pgdata} was made by PostgreSQL {major}, "
                    f"ROAR runs {embedded.POSTGRES_MAJOR}: `roar db upgrade` upgrades it"
                )
            else:
                out.print(f"embedded PostgreSQL: not running (data dir {state.pgdata}; any roar command starts it)")
            raise typer.Exit(3)
        out.print(f"embedded PostgreSQL: running, pid {state.pid}, data dir {state.pgdata}")
    url = dbconnect.owner_url(settings)
    try:
        current, head = migrate.current_revision(url), migrate.head_revision()
    except Exception as exc:
        raise fail(f"cannot reach the database: {exc}", 3) from exc
    out.print(f"schema revision: {current or 'none'} (latest {head})")
    with psycopg.connect(url) as conn:
        if distribution.is_citus(conn):
            pending = distribution.pending(conn)
            nodes = len(distribution.workers(conn))
            placed = "tables placed as planned" if not pending else f"not placed yet: {', '.join(pending)}"
            out.print(f"Citus coordinator with {nodes} worker(s); {placed}"
                      + ("" if not pending else " (`roar db distribute`)"))  # fmt: skip


def _url_of(role: str) -> str:
    """The URL of ``role``, once the schema (which creates roar_client and roar_learner) is in place."""
    settings = load_settings()
    chosen = _role(role)
    if chosen != "owner":
        ensure_migrated(settings)
    return dbconnect.role_url(settings, chosen)


@db_app.command("url")
def db_url(role: RoleOption = "client") -> None:
    """Print a libpq URL for psql, psycopg or any PostgreSQL client (migrating a fresh embedded database first)."""
    print(_url_of(role))


@db_app.command("psql", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def db_psql(ctx: typer.Context, role: RoleOption = "client") -> None:
    """Open an interactive psql session; further arguments go to psql, as in `roar db psql -c 'SELECT 1'`."""
    url = _url_of(role)
    psql = shutil.which("psql", path=str(embedded.bin_dir())) or shutil.which("psql")
    if psql is None:
        raise fail("psql not found")
    os.execv(psql, [psql, url, *ctx.args])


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
    placed = migrate.upgrade(url)
    out.print(f"already at revision {head}" if current == head else f"migrated from {current or 'nothing'} to {head}")
    if placed:
        out.print(f"Citus: {len(placed)} step(s) placing the schema on the cluster (docs/scaling.md)")


def _coordinator() -> psycopg.Connection:
    url = dbconnect.owner_url(load_settings())
    conn = psycopg.connect(url, autocommit=True)
    if not distribution.is_citus(conn):
        conn.close()
        raise fail("this database has no Citus extension: point ROAR_DATABASE_URL at a Citus coordinator "
                   "(`roar db cluster start` runs one here)", 2)  # fmt: skip
    return conn


@db_app.command("distribute")
def db_distribute() -> None:
    """On a Citus coordinator: place the tables as docs/scaling.md plans (idempotent; `roar migrate` does it too)."""
    with _coordinator() as conn, conn.transaction():
        done = distribution.distribute(conn)
    out.print("\n".join(done) if done else "already placed as planned")


@db_app.command("rebalance")
def db_rebalance() -> None:
    """On a Citus coordinator: spread the shards over every worker (after adding one); reads and writes go on."""
    with _coordinator() as conn:
        result = distribution.rebalance(conn)
    out.print("the shards were balanced already" if result.job is None
              else f"rebalanced: {result.moves} shard move(s), job {result.job} {result.state}")  # fmt: skip
