"""What ROAR asks PostgreSQL about streaming replication: WAL positions, recovery state, lag, slots.

Positions (LSNs) travel as text (``"0/3020DF0"``) between the database and
clients, and are compared in Python as integers (:func:`lsn_value`): the API
decides per request whether a standby has replayed a caller's write, and one
integer comparison is cheaper than asking PostgreSQL.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import timedelta

import psycopg

from roar.db.catalog import IDENTITY, DictConnection
from roar.db.connect import one

LSN = re.compile(r"^[0-9A-Fa-f]{1,8}/[0-9A-Fa-f]{1,8}$")


def lsn_value(text: str) -> int:
    """``"16/B374D848"`` as the 64-bit position it spells; ValueError for anything else."""
    if not LSN.match(text):
        raise ValueError(f"not a WAL position (LSN) like '0/3020DF0': {text!r}")
    high, low = text.split("/")
    return (int(high, 16) << 32) | int(low, 16)


def lsn_text(value: int) -> str:
    return f"{value >> 32:X}/{value & 0xFFFFFFFF:X}"


def commit_position(conn: psycopg.Connection) -> str:
    """The primary's WAL write position, read after a commit on ``conn``: at or past that commit's record.

    A commit returns once its WAL is flushed, so the write position read
    afterwards covers it; a standby that has replayed up to this position
    shows the commit (read-your-writes for ``POST /v1/observations``).
    """
    autocommit = conn.autocommit
    conn.autocommit = True  # after the commit: no transaction of its own to leave open (or roll back) in the pool
    try:
        return str(one(conn, "SELECT pg_current_wal_lsn()::text")[0])
    finally:
        conn.autocommit = autocommit


async def primary_position(conn: DictConnection) -> int:
    """The primary's WAL write position now (the API samples it to bound how stale a standby is)."""
    cur = await conn.execute("SELECT pg_current_wal_lsn()::text AS lsn")
    row = await cur.fetchone()
    assert row is not None
    return lsn_value(row["lsn"])


@dataclass(frozen=True)
class StandbyPosition:
    in_recovery: bool  # False: promoted (or not a standby at all), so it no longer follows the primary
    replayed: int | None  # the replay position; None on a server that never was a standby


async def standby_position(conn: DictConnection) -> StandbyPosition:
    """Recovery state and replay position of a standby, in one round trip (checked before every read)."""
    cur = await conn.execute("SELECT pg_is_in_recovery() AS r, pg_last_wal_replay_lsn()::text AS lsn")
    row = await cur.fetchone()
    assert row is not None
    return StandbyPosition(row["r"], lsn_value(row["lsn"]) if row["lsn"] else None)


async def identity(conn: DictConnection) -> str:
    """The cluster's system identifier and the database name: a standby made by pg_basebackup shares both."""
    cur = await conn.execute(f"SELECT ({IDENTITY}) AS identity")
    row = await cur.fetchone()
    assert row is not None
    return str(row["identity"])


# -- the local standbys' side (`roar db replica`), synchronous, as the owner -----------------------------------------


@dataclass(frozen=True)
class Sender:
    """One standby's connection as the primary sees it (pg_stat_replication)."""

    state: str
    behind_bytes: int | None  # WAL written on the primary and not yet replayed there
    replay_lag: timedelta | None  # PostgreSQL's own measure; NULL once caught up and idle


def senders(conn: psycopg.Connection) -> dict[str, Sender]:
    """The primary's WAL senders by application_name (local standbys use their slot's name)."""
    rows = conn.execute(
        "SELECT application_name, state, pg_wal_lsn_diff(pg_current_wal_lsn(), replay_lsn)::bigint, replay_lag "
        "FROM pg_stat_replication"
    ).fetchall()
    return {name: Sender(state, behind, lag) for name, state, behind, lag in rows}


def replay_state(conn: psycopg.Connection) -> tuple[bool, str | None, timedelta | None]:
    """(in recovery, replay position, delay the standby is configured to keep) as a standby reports it."""
    return one(
        conn,
        "SELECT pg_is_in_recovery(), pg_last_wal_replay_lsn()::text, "
        "current_setting('recovery_min_apply_delay')::interval",
    )


def slot_exists(conn: psycopg.Connection, slot: str) -> bool:
    return conn.execute("SELECT 1 FROM pg_replication_slots WHERE slot_name = %s", (slot,)).fetchone() is not None


def slots_like(conn: psycopg.Connection, prefix: str) -> list[str]:
    """Physical replication slots whose name starts with ``prefix``."""
    rows = conn.execute(
        "SELECT slot_name FROM pg_replication_slots WHERE starts_with(slot_name, %s) ORDER BY 1", (prefix,)
    ).fetchall()
    return [name for (name,) in rows]


def end_sender(conn: psycopg.Connection, slot: str) -> None:
    """Terminate the WAL sender still holding ``slot`` (its standby was stopped or promoted)."""
    conn.execute(
        "SELECT pg_terminate_backend(active_pid) FROM pg_replication_slots WHERE slot_name = %s AND active", (slot,)
    )


def drop_slot(conn: psycopg.Connection, slot: str) -> bool:
    """Drop a physical replication slot that no standby is using; False when there was none (or it is in use)."""
    row = conn.execute(
        "SELECT pg_drop_replication_slot(slot_name) FROM pg_replication_slots WHERE slot_name = %s AND NOT active",
        (slot,),
    ).fetchone()
    return row is not None


def wal_position(conn: psycopg.Connection) -> int:
    """The primary's WAL write position (synchronous; tests and benchmarks wait for a standby to reach it)."""
    return lsn_value(str(one(conn, "SELECT pg_current_wal_lsn()::text")[0]))


def replayed_position(conn: psycopg.Connection) -> int | None:
    """A standby's replay position (synchronous); None when the server is not replaying."""
    text = one(conn, "SELECT pg_last_wal_replay_lsn()::text")[0]
    return lsn_value(text) if text else None
