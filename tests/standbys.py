"""Real hot standbys of the session's PostgreSQL, for the tests of replication (no mocks: pg_basebackup, WAL replay).

A standby copies the whole cluster, so it holds every test's database; a
test points its reads at its own database on the standby. Each standby has
a name of its own and is removed when its block ends (the session server's
folder is deleted at the end, and a standby left running there would
outlive it).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlsplit

import psycopg

from roar.db import embedded, replication, standby
from roar.settings import Settings


def database_of(settings: Settings) -> str:
    assert settings.database_url is not None
    return urlsplit(settings.database_url).path.lstrip("/")


@contextmanager
def standby_of(server, delay: float | None = None) -> Iterator[standby.Standby]:
    """A running standby of the session server (``server``: the pg_server fixture), removed afterwards."""
    name = f"t_{uuid.uuid4().hex[:10]}"
    made = standby.start(server.settings, name, delay)
    try:
        yield made
    finally:
        if name in {s.name for s in standby.standbys(server.settings)}:  # the test may have removed it itself
            standby.remove(server.settings, name)


def url_on(made: standby.Standby, database: str, user: str = "roar_client") -> str:
    """The URL of ``database`` on the standby ``made``."""
    assert made.socket_dir is not None, "the standby is running"
    return embedded.url(made.socket_dir, user, database)


def primary_position(server) -> int:
    with psycopg.connect(server.maintenance_url, autocommit=True) as conn:
        return replication.wal_position(conn)


def wait_replayed(made: standby.Standby, position: int, timeout: float = 30.0) -> float:
    """Wait until the standby has replayed ``position``; return how long that took."""
    started = time.monotonic()
    with psycopg.connect(url_on(made, "postgres", "postgres"), autocommit=True) as conn:
        while (replayed := replication.replayed_position(conn)) is None or replayed < position:
            if time.monotonic() - started > timeout:
                raise AssertionError(f"the standby has not replayed {replication.lsn_text(position)} in {timeout} s")
            time.sleep(0.02)
    return time.monotonic() - started
