"""SQL of the worker's jobs: claims on tables, wake-ups, and the records of learner runs.

* **claims** — one ``roar.refit_job`` row per learned table, taken with
  ``FOR UPDATE SKIP LOCKED``; a claim whose heartbeat is older than the
  timeout, or whose worker process on this host is gone, is taken over, and
  the runs left ``running`` are marked ``abandoned`` with what happened: the
  worker died, this worker lost its connection, or the claim expired --
  while the database was away (its last heartbeat is older than the
  server's start), or with the database up;
* **wake-ups** — ``LISTEN roar_change`` (the outbox, not the notification, is
  the record of work: see :mod:`roar.db.predictions` for how it is marked);
* **runs** — ``roar.model_run``, started before a refit and finished, failed
  or abandoned after it.
"""

from __future__ import annotations

import json
import math
import os
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import psycopg

from roar.db.connect import scalar


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass(frozen=True)
class Claim:
    table_name: str
    kind: str
    pending: int
    abandoned: int = 0  # runs of this table left 'running' by an earlier claim, now marked abandoned
    reasons: tuple[str, ...] = ()  # why, one per abandoned run


def listen(conn: psycopg.Connection) -> None:
    """Subscribe an autocommit connection to the outbox's wake-ups."""
    conn.execute("LISTEN roar_change")


def _dead_local_workers(conn: psycopg.Connection) -> list[str]:
    """Workers on this host whose process no longer exists (a kill -9 leaves its claim behind)."""
    host = socket.gethostname()
    dead = []
    for (worker,) in conn.execute("SELECT DISTINCT worker FROM roar.refit_job WHERE worker LIKE %s", (f"{host}:%",)):
        try:
            pid = int(worker.rsplit(":", 1)[1])
            os.kill(pid, 0)
        except ProcessLookupError:
            dead.append(worker)
        except (ValueError, PermissionError):
            continue
    return dead


def claim(conn: psycopg.Connection, me: str, claim_timeout: float, resting: Sequence[str] = ()) -> Claim | None:
    """Claim one table with pending outbox entries, or return None. Commits.

    Tables in ``resting`` (this worker's back-off list) are passed over.
    """
    with conn.transaction():
        dead = _dead_local_workers(conn)
        # the pending work first, then the claim: under Citus the outbox is distributed and a query correlating
        # it with the coordinator's refit_job is not planned; the oldest pending entry decides the order
        pending = conn.execute(
            "SELECT table_name, count(*) FROM roar.change WHERE processed_run IS NULL AND NOT table_name = ANY(%s) "
            "GROUP BY table_name ORDER BY min(created_at), table_name",
            (list(resting),),
        ).fetchall()
        if not pending:
            return None
        order = [table for table, _ in pending]
        row = conn.execute(
            """
            SELECT j.table_name, j.kind, j.heartbeat_at < pg_postmaster_start_time() AS away
            FROM roar.refit_job j
            WHERE (j.worker IS NULL OR j.worker = %(me)s OR j.worker = ANY(%(dead)s)
                   OR j.heartbeat_at < now() - make_interval(secs => %(timeout)s))
              AND j.table_name = ANY(%(order)s)
            ORDER BY array_position(%(order)s, j.table_name)
            LIMIT 1
            FOR UPDATE OF j SKIP LOCKED
            """,
            {"me": me, "dead": dead, "timeout": claim_timeout, "order": order},
        ).fetchone()
        if row is None:
            return None
        table, kind, away = row
        conn.execute(
            "UPDATE roar.refit_job SET worker = %s, claimed_at = now(), heartbeat_at = now() WHERE table_name = %s",
            (me, table),
        )
        # whoever held this table before is not running anything on it now: its runs end, with the reason; read
        # first, then written: Citus refuses a function that is not IMMUTABLE in a CASE of an UPDATE (model_run is
        # a reference table there)
        ended = conn.execute(
            """
            SELECT id, CASE
                WHEN worker = ANY(%(dead)s) THEN format('its worker died (%%s)', worker)
                WHEN worker = %(me)s THEN format('this worker (%%s) lost its connection to the database '
                                                 'during the run', worker)
                WHEN %(away)s::boolean THEN format(
                    'the claim of %%s expired while the database was away (it started again at %%s); that '
                    'worker may still be running, and gives the table up', coalesce(worker, '?'),
                    pg_postmaster_start_time())
                ELSE format('the claim of %%s expired: no heartbeat for more than %%s s', coalesce(worker, '?'),
                            %(timeout)s::text) END
            FROM roar.model_run WHERE table_name = %(table)s AND status = 'running' ORDER BY id
            """,
            {"dead": dead, "me": me, "away": bool(away), "timeout": f"{claim_timeout:g}", "table": table},
        ).fetchall()
        for run, reason in ended:
            conn.execute(
                "UPDATE roar.model_run SET status = 'abandoned', finished_at = now(), metrics = metrics || %s::jsonb "
                "WHERE id = %s",
                (json.dumps({"reason": reason}), run),
            )
        reasons = [reason for _, reason in ended]
    return Claim(table, kind, int(dict(pending)[table]), len(reasons), tuple(reasons))


def heartbeat(conn: psycopg.Connection, table_name: str, me: str) -> bool:
    """Refresh the claim; False when it was lost to another worker."""
    cur = conn.execute(
        "UPDATE roar.refit_job SET heartbeat_at = now() WHERE table_name = %s AND worker = %s", (table_name, me)
    )
    conn.commit()
    return cur.rowcount == 1


def release(conn: psycopg.Connection, table_name: str, me: str) -> None:
    conn.execute("UPDATE roar.refit_job SET worker = NULL WHERE table_name = %s AND worker = %s", (table_name, me))
    conn.commit()


def prune_outbox(conn: psycopg.Connection, keep_seconds: float = 3600.0) -> int:
    """Delete processed outbox entries older than ``keep_seconds`` (they were kept for inspection)."""
    removed = conn.execute(
        "DELETE FROM roar.change WHERE processed_run IS NOT NULL AND created_at < now() - make_interval(secs => %s)",
        (keep_seconds,),
    ).rowcount
    conn.commit()
    return removed


# ------------------------------------------------------------------ runs
def start_run(conn: psycopg.Connection, table_name: str, learner: str, me: str) -> int:
    run = scalar(
        conn,
        "INSERT INTO roar.model_run (table_name, learner, worker) VALUES (%s, %s, %s) RETURNING id",
        (table_name, learner, me),
    )
    conn.commit()
    return int(run)


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended: its status and what it learned (None keeps what the run's row already says)."""

    status: str
    metrics: dict[str, Any] = field(default_factory=dict)
    learner: str | None = None
    params: dict[str, Any] | None = None
    rows_trained: int | None = None
    cells_predicted: int | None = None


def _finite(value: Any) -> Any:
    """``value`` with NaN and the infinities as null: JSON has no such numbers, and PostgreSQL refuses the
    ``NaN`` that ``json.dumps`` writes, which would fail the run's whole write for one figure."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def end_run(conn: psycopg.Connection, run: int, outcome: RunOutcome) -> None:
    """Record the outcome in ``roar.model_run``; the caller commits (with the predictions, for a finished run)."""
    conn.execute(
        "UPDATE roar.model_run SET status = %s, finished_at = now(), metrics = metrics || %s, "
        "learner = coalesce(%s, learner), params = coalesce(%s, params), "
        "rows_trained = coalesce(%s, rows_trained), cells_predicted = coalesce(%s, cells_predicted) WHERE id = %s",
        (
            outcome.status,
            json.dumps(_finite(outcome.metrics), default=str),
            outcome.learner,
            None if outcome.params is None else json.dumps(_finite(outcome.params), default=str),
            outcome.rows_trained,
            outcome.cells_predicted,
            run,
        ),
    )
