"""Connection URLs and connections for ROAR's three database roles.

* ``owner``   – the account migrations run as (the embedded superuser, or ROAR_DATABASE_URL).
* ``client``  – ``roar_client``: reads everything, writes observations, never predictions.
* ``learner`` – ``roar_learner``: writes predictions and model runs.

The privileges are enforced by PostgreSQL itself (grants and triggers in the
migration); this module only decides which account a connection uses.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal
from urllib.parse import urlsplit, urlunsplit

import psycopg
from psycopg.abc import Params, QueryNoTemplate

from roar.db import embedded
from roar.settings import Settings

Role = Literal["owner", "client", "learner"]
ROLE_NAMES: dict[Role, str] = {"client": "roar_client", "learner": "roar_learner"}


class DatabaseUnavailable(RuntimeError):
    """Raised when the configured PostgreSQL cannot be reached."""


def with_user(url: str, user: str) -> str:
    """Return ``url`` with its user replaced (and any password dropped)."""
    parts = urlsplit(url)
    host = parts.netloc.rsplit("@", 1)[-1]
    return urlunsplit(parts._replace(netloc=f"{user}@{host}"))


def owner_url(settings: Settings, start_server: bool = True) -> str:
    """URL of the owner account; starts the embedded server on demand unless ``start_server`` is False.

    Long-running processes reconnect with ``start_server=False``: a server
    the user stopped (`roar db stop`) must stay stopped.
    """
    if settings.database_url is not None:
        return settings.database_url
    if start_server:
        return embedded.start(settings)
    running = embedded.status(settings)
    if not running.running or running.socket_dir is None:
        raise DatabaseUnavailable(
            f"the embedded PostgreSQL in {settings.pgdata} is not running (stopped with `roar db stop`?); "
            "start it with `roar db start`"
        )
    return embedded.url(running.socket_dir, embedded.SUPERUSER, settings.database_name)


def role_url(settings: Settings, role: Role, start_server: bool = True) -> str:
    if role == "owner":
        return owner_url(settings, start_server)
    explicit = settings.client_url if role == "client" else settings.learner_url
    return explicit or with_user(owner_url(settings, start_server), ROLE_NAMES[role])


def connect(
    settings: Settings, role: Role = "client", start_server: bool = True, **kwargs: object
) -> psycopg.Connection:
    """Open a psycopg connection as ``role``, with a clear error when the server is down.

    A learner session starts with the catalogue-only search path and the
    worker's lock timeout, whatever the role's defaults in this database say
    (a database cloned from a template does not inherit them).
    """
    url = role_url(settings, role, start_server)
    if role == "learner":
        lock = f"{max(int(settings.worker_lock_timeout * 1000), 1)}ms"
        kwargs["options"] = f"-c search_path={LEARNER_SEARCH_PATH.replace(' ', '')} -c lock_timeout={lock}"
    try:
        return psycopg.connect(url, **kwargs)  # type: ignore[arg-type]
    except psycopg.OperationalError as exc:
        raise DatabaseUnavailable(f"cannot connect to PostgreSQL as {role}: {exc}") from exc


# The learner's sessions resolve names in the catalogue only (migration 0009 makes it the role's default):
# a client may create functions in public, and a better-matching overload there would otherwise run with the
# learner's rights.
LEARNER_SEARCH_PATH = "pg_catalog, pg_temp"


def reset_settings(conn: psycopg.Connection) -> None:
    """Put every setting back to the session's defaults after running code a client owns.

    A watched table's triggers or policies may change any setting (``set_config(..., false)`` inside a
    function outlives the function): the search path, ``statement_timeout``, ``extra_float_digits``,
    ``application_name`` ... ``RESET ALL`` returns each to the value the session started with (the
    connection's options included), so the rest of the transaction runs with the learner's settings. It is
    transactional and allowed inside a transaction, unlike ``DISCARD ALL``; what it cannot undo (the current
    transaction made read-only, temporary tables, session locks) is why such code runs in a session of its
    own (:func:`isolated`).
    """
    conn.execute("RESET ALL")


class ClientCodeFailed(RuntimeError):
    """Work that runs a client's code (a watched table's triggers, policies, column types) failed.

    Whatever the error -- even one whose SQLSTATE claims a lost connection or a shutdown -- it is that
    table's failure, recorded on its run, and never mistaken for the database going away.
    """


@contextmanager
def isolated(settings: Settings, what: str) -> Iterator[psycopg.Connection]:
    """A learner session of its own for work that runs a client's code, closed when the work is done.

    The code a table's owner attaches to it runs inside the learner's session (as ``roar_filler``, without
    the learner's rights, but in the same backend). Closing the session is the only reset that covers
    everything such code can leave behind -- settings, a read-only default, temporary tables planted under
    the learner's names, advisory locks, prepared plans -- including what later PostgreSQL versions add;
    ``RESET ALL`` or ``DISCARD`` would each cover a list. The work stays one transaction (its predictions,
    outbox marks and run record commit together), so nothing is lost by using another session.

    An error raised by the database in here becomes :class:`ClientCodeFailed`, except a broken connection
    (the server really went away: the caller reconnects) and a lock wait that timed out (the table is
    tried again later).
    """
    conn = connect(settings, "learner", start_server=False)
    try:
        yield conn
    except psycopg.errors.LockNotAvailable:
        raise
    except psycopg.Error as exc:
        if conn.broken:
            raise
        raise ClientCodeFailed(f"the {what} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        conn.close()


def one(conn: psycopg.Connection, query: QueryNoTemplate, params: Params | None = None) -> tuple[Any, ...]:
    """The single row a statement always returns (an aggregate, ``RETURNING``, a function call).

    A missing row there is a bug, not an empty answer; this says so instead of a ``TypeError`` on ``None``.
    """
    row = conn.execute(query, params).fetchone()
    if row is None:
        raise RuntimeError(f"expected one row, got none from: {query!r}")
    return row


def scalar(conn: psycopg.Connection, query: QueryNoTemplate, params: Params | None = None) -> Any:
    """The first column of :func:`one`."""
    return one(conn, query, params)[0]
