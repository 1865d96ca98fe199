"""Connection URLs and connections for ROAR's three database roles.

* ``owner``   – the account migrations run as (the embedded superuser, or ROAR_DATABASE_URL).
* ``client``  – ``roar_client``: reads everything, writes observations, never predictions.
* ``learner`` – ``roar_learner``: writes predictions and model runs.

The privileges are enforced by PostgreSQL itself (grants and triggers in the
migration); this module only decides which account a connection uses.
"""

from __future__ import annotations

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


def restore_search_path(conn: psycopg.Connection) -> None:
    """Reassert the learner's search path after running code a client owns (a watched table's triggers or
    policies may SET it, and a plain SET inside a function outlives the function)."""
    conn.execute(f"SET search_path = {LEARNER_SEARCH_PATH}")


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
