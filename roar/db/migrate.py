"""Apply and check ROAR's Alembic migrations (script location: ``migrations/``)."""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import psycopg
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import create_engine
from sqlalchemy.pool import NullPool

from roar.db.connect import DatabaseUnavailable


def script_location() -> Path:
    """``migrations/`` of a source checkout, or the copy packed into a wheel."""
    package_dir = Path(__file__).resolve().parent.parent
    for candidate in (package_dir.parent / "migrations", package_dir / "_migrations"):
        if (candidate / "env.py").exists():
            return candidate
    raise FileNotFoundError("ROAR's migrations/ folder was not found next to the package")


def _config() -> Config:
    config = Config()
    config.set_main_option("script_location", str(script_location()))
    return config


def _engine(url: str):
    # psycopg parses the libpq URL itself (including ?host=/socket/dir)
    def creator() -> psycopg.Connection:
        try:
            return psycopg.connect(url)
        except psycopg.OperationalError as exc:
            raise DatabaseUnavailable(f"cannot connect to PostgreSQL: {exc}") from exc

    return create_engine("postgresql+psycopg://", creator=creator, poolclass=NullPool)


@functools.cache
def head_revision() -> str:
    """The newest migration's revision (read once: parsing the migration scripts costs milliseconds)."""
    head = ScriptDirectory.from_config(_config()).get_current_head()
    assert head is not None, "no migrations found"
    return head


def current_revision(url: str) -> str | None:
    with _engine(url).connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(url: str, revision: str = "head", distribute: bool = True) -> list[str]:
    """Bring the database at ``url`` up to ``revision``; a no-op when it is already there.

    On a Citus coordinator the nodes are prepared first and, with ``distribute``, the tables are placed after
    (:mod:`roar.db.distribution`); the steps taken there are returned (none on one PostgreSQL).
    """
    from roar.db import distribution

    with _connect(url, autocommit=True) as conn:
        citus = distribution.is_citus(conn)
        if citus:
            distribution.prepare(conn)
    config = _config()
    with _engine(url).begin() as conn:
        # serialise concurrent `roar migrate` runs against the same database
        conn.exec_driver_sql("SELECT pg_advisory_xact_lock(hashtext('roar.migrate'))")
        if citus:
            # a migration switches roles between statements, and what one role's connection to a worker created is
            # invisible to the next role's until commit: objects are created on the coordinator only, and reach
            # the workers with distribute() (roar.db.distribution explains)
            conn.exec_driver_sql("SET LOCAL citus.create_object_propagation = deferred")
            conn.exec_driver_sql("SET LOCAL citus.enable_unsafe_triggers = on")
        config.attributes["connection"] = conn
        command.upgrade(config, revision)
    if not (citus and distribute):
        return []
    with _connect(url) as conn:
        done = distribution.distribute(conn)
        conn.commit()
    return done


def _connect(url: str, autocommit: bool = False) -> psycopg.Connection:
    try:
        return psycopg.connect(url, autocommit=autocommit)
    except psycopg.OperationalError as exc:
        raise DatabaseUnavailable(f"cannot connect to PostgreSQL: {exc}") from exc


def is_current(url: str) -> bool:
    return current_revision(url) == head_revision()


@contextmanager
def fresh_database() -> Iterator[str]:
    """A throw-away embedded server with a freshly migrated database: the owner URL, for the generators.

    Never the user's own database: it may have been migrated by other code
    (another checkout shares the default data directory), and what is
    generated must be what the migrations build, from nothing.
    """
    from roar.db import embedded
    from roar.settings import Settings

    with tempfile.TemporaryDirectory(prefix="roar-generate-") as tmp:
        settings = Settings(data_dir=Path(tmp), database_url=None, database_name="roar")
        url = embedded.start(settings)
        try:
            upgrade(url)
            yield url
        finally:
            embedded.stop(settings)
