"""SQL of the learning loop: claims, snapshots, model runs and guarded writes.

Everything the worker does to the database is here, so that its guarantees
can be read in one place:

* **claims** — one ``roar.refit_job`` row per table, taken with
  ``FOR UPDATE SKIP LOCKED``; a claim whose heartbeat is older than the
  timeout, or whose worker process on this host is gone, is taken over;
* **snapshots** — a refit reads its table in one REPEATABLE READ transaction
  and remembers that transaction's ``pg_current_snapshot()``;
* **guarded writes** — predictions go in one transaction that only touches
  cells that are still NULL or still hold a prediction, and marks processed
  exactly the outbox entries visible in the snapshot (an entry committed
  during training stays pending and triggers the next refit).
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import psycopg
from psycopg import sql


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


# ------------------------------------------------------------------ claims
@dataclass(frozen=True)
class Claim:
    table_name: str
    kind: str
    pending: int
    abandoned: int = 0  # runs of this table left 'running' by a worker that died, now marked abandoned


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


def claim(conn: psycopg.Connection, me: str, claim_timeout: float) -> Claim | None:
    """Claim one table with pending outbox entries, or return None. Commits."""
    with conn.transaction():
        dead = _dead_local_workers(conn)
        row = conn.execute(
            """
            SELECT j.table_name, j.kind,
                   (SELECT count(*) FROM roar.change c
                     WHERE c.table_name = j.table_name AND c.processed_run IS NULL) AS pending
            FROM roar.refit_job j
            WHERE (j.worker IS NULL OR j.worker = %(me)s OR j.worker = ANY(%(dead)s)
                   OR j.heartbeat_at < now() - make_interval(secs => %(timeout)s))
              AND EXISTS (SELECT 1 FROM roar.change c
                          WHERE c.table_name = j.table_name AND c.processed_run IS NULL)
            ORDER BY (SELECT min(c.id) FROM roar.change c
                      WHERE c.table_name = j.table_name AND c.processed_run IS NULL)
            LIMIT 1
            FOR UPDATE OF j SKIP LOCKED
            """,
            {"me": me, "dead": dead, "timeout": claim_timeout},
        ).fetchone()
        if row is None:
            return None
        conn.execute(
            "UPDATE roar.refit_job SET worker = %s, claimed_at = now(), heartbeat_at = now() WHERE table_name = %s",
            (me, row[0]),
        )
        # whoever held this table before cannot be running anything on it now: its runs died with it
        abandoned = conn.execute(
            "UPDATE roar.model_run SET status = 'abandoned', finished_at = now(), "
            "metrics = metrics || jsonb_build_object('reason', 'its worker died (' || coalesce(worker, '?') || ')') "
            "WHERE table_name = %s AND status = 'running'",
            (row[0],),
        ).rowcount
    return Claim(row[0], row[1], int(row[2]), abandoned)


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


def pending_tables(conn: psycopg.Connection) -> list[str]:
    rows = conn.execute(
        "SELECT DISTINCT c.table_name FROM roar.change c JOIN roar.refit_job j USING (table_name) "
        "WHERE c.processed_run IS NULL"
    ).fetchall()
    conn.commit()
    return [r[0] for r in rows]


# ------------------------------------------------------------------ runs
def start_run(conn: psycopg.Connection, table_name: str, learner: str, params: dict, me: str) -> int:
    run = conn.execute(
        "INSERT INTO roar.model_run (table_name, learner, params, worker) VALUES (%s, %s, %s, %s) RETURNING id",
        (table_name, learner, json.dumps(params, default=str), me),
    ).fetchone()[0]
    conn.commit()
    return int(run)


def end_run(
    conn: psycopg.Connection,
    run: int,
    status: str,
    metrics: dict,
    commit: bool = True,
    learner: str | None = None,
    params: dict | None = None,
    rows_trained: int | None = None,
    cells_predicted: int | None = None,
) -> None:
    conn.execute(
        "UPDATE roar.model_run SET status = %s, finished_at = now(), metrics = metrics || %s, "
        "learner = coalesce(%s, learner), params = coalesce(%s, params), "
        "rows_trained = coalesce(%s, rows_trained), cells_predicted = coalesce(%s, cells_predicted) WHERE id = %s",
        (
            status,
            json.dumps(metrics, default=str),
            learner,
            None if params is None else json.dumps(params, default=str),
            rows_trained,
            cells_predicted,
            run,
        ),
    )
    if commit:
        conn.commit()


# ------------------------------------------------------------------ snapshots
@dataclass
class Snapshot:
    """What one refit trains on, read in a single REPEATABLE READ transaction."""

    table_name: str
    pg_snapshot: str
    rows: dict[str, list[tuple]] = field(default_factory=dict)


def read_snapshot(conn: psycopg.Connection, table_name: str, queries: dict[str, str]) -> Snapshot:
    """Run ``queries`` (name → SQL) in one REPEATABLE READ transaction, with its pg_snapshot."""
    conn.rollback()
    conn.isolation_level = psycopg.IsolationLevel.REPEATABLE_READ
    try:
        with conn.transaction():
            snap = conn.execute("SELECT pg_current_snapshot()::text").fetchone()[0]
            result = Snapshot(table_name, snap)
            for name, query in queries.items():
                result.rows[name] = conn.execute(query).fetchall()
    finally:
        conn.isolation_level = None
    return result


SNAPSHOT_QUERIES: dict[str, dict[str, str]] = {
    "action_object": {
        "observed": "SELECT object, action, role, relation FROM roar.affordance WHERE provenance = 'observed'",
        "requested": "SELECT DISTINCT object, action, role FROM roar.affordance WHERE provenance <> 'observed'",
    },
    "interaction": {
        # one effect per cell: the observation with the largest total confidence
        "observed": (
            "SELECT DISTINCT ON (action, object, other_object) action, object, other_object, effect "
            "FROM (SELECT action, object, other_object, effect, sum(coalesce(confidence, 1)) AS weight "
            "      FROM roar.interaction WHERE source <> 'predicted' AND effect IS NOT NULL "
            "      GROUP BY 1, 2, 3, 4) v "
            "ORDER BY action, object, other_object, weight DESC, effect"
        ),
        "requested": (
            "SELECT DISTINCT i.action, i.object, i.other_object FROM roar.interaction i "
            "WHERE i.effect IS NULL AND NOT EXISTS (SELECT 1 FROM roar.interaction o WHERE o.action = i.action "
            "AND o.object = i.object AND o.other_object IS NOT DISTINCT FROM i.other_object "
            "AND o.source <> 'predicted' AND o.effect IS NOT NULL)"
        ),
        "actions": "SELECT name, arity FROM roar.action WHERE cardinality(effects) > 0",
    },
    "object_feature": {
        "cells": (
            "SELECT object, feature, bool_or(relation) FILTER (WHERE source <> 'predicted'), "
            "avg(value) FILTER (WHERE source <> 'predicted') FROM roar.object_feature GROUP BY 1, 2"
        ),
        "kinds": "SELECT name, kind FROM roar.feature",
    },
}

FEATURES_QUERY = (
    "SELECT object, feature, avg(value) FROM roar.object_feature "
    "WHERE value IS NOT NULL AND source <> 'predicted' GROUP BY 1, 2"
)


def watched_queries(conn: psycopg.Connection, table_name: str) -> tuple[dict[str, str], dict[str, Any]]:
    """Snapshot queries of a watched table and its description (keys, value columns and their types)."""
    row = conn.execute(
        "SELECT relation::oid, key_columns, value_columns FROM roar.watched_table WHERE table_name = %s",
        (table_name,),
    ).fetchone()
    conn.commit()
    if row is None:
        raise LookupError(f"{table_name} is not watched")
    oid, keys, values = row
    types = dict(
        conn.execute(
            "SELECT attname, format_type(atttypid, atttypmod) FROM pg_attribute WHERE attrelid = %s AND attnum > 0",
            (oid,),
        ).fetchall()
    )
    conn.commit()
    columns = sql.SQL(", ").join(sql.Identifier(c) for c in [*keys, *values]).as_string(conn)
    queries = {
        "rows": f"SELECT {columns} FROM {table_name}",
        "predicted": (
            "SELECT row_key, column_name, value FROM roar.cell_prediction "
            f"WHERE table_name = {sql.Literal(table_name).as_string(conn)}"
        ),
    }
    return queries, {"keys": list(keys), "values": list(values), "types": types}


# ------------------------------------------------------------------ guarded writes
@dataclass(frozen=True)
class CellSpec:
    """How a knowledge table stores a prediction: its key columns and its value column."""

    table: str
    keys: tuple[str, ...]
    value: str
    value_type: str


CELL_SPECS = {
    "action_object": CellSpec("action_object", ("action", "role", "object"), "relation", "boolean"),
    "interaction": CellSpec("interaction", ("action", "object", "other_object"), "effect", "text"),
}


def _match(spec: CellSpec, left: str, right: str) -> str:
    """Join condition on the cell key; NULL-able keys compare through coalesce so the join can hash."""
    return " AND ".join(f"coalesce({left}.{k}, '') = coalesce({right}.{k}, '')" for k in spec.keys)


# A prediction whose value is unchanged and whose confidence moved less than this is left as it is:
# rewriting it would cost two row-trigger calls per cell per refit for no visible difference.
CONFIDENCE_RESOLUTION = 0.01


def _refresh_predicted_rows(
    conn: psycopg.Connection,
    *,
    table: str,
    match: str,
    pending: str,
    keys: Sequence[str],
    values: dict[str, str],
    run: int,
) -> int:
    """Bring the predicted rows of ``table`` (alias t) in line with temp table roar_prediction (alias p).

    ``values`` maps each value column of the table to its column in p. Only
    rows whose value changed, or whose confidence moved by at least
    CONFIDENCE_RESOLUTION, are updated, so an unchanged cell keeps the model
    run that first predicted its value; cells without a predicted row get
    one. ``pending`` restricts p to the cells not filled in place.
    """
    changed = " OR ".join(f"t.{column} IS DISTINCT FROM p.{source}" for column, source in values.items())
    assignments = ", ".join(f"{column} = p.{source}" for column, source in values.items())
    updated = conn.execute(
        f"UPDATE {table} t SET {assignments}, confidence = p.confidence, model_run = %s "
        f"FROM roar_prediction p WHERE t.source = 'predicted' AND {match} AND {pending} "
        f"AND ({changed} OR t.confidence IS NULL OR abs(t.confidence - p.confidence) >= %s)",
        (run, CONFIDENCE_RESOLUTION),
    ).rowcount
    inserted = conn.execute(
        f"INSERT INTO {table} ({', '.join([*keys, *values])}, confidence, source, model_run) "
        f"SELECT {', '.join([*(f'p.{k}' for k in keys), *(f'p.{v}' for v in values.values())])}, "
        f"p.confidence, 'predicted', %s FROM roar_prediction p "
        f"WHERE {pending} AND NOT EXISTS (SELECT 1 FROM {table} t WHERE t.source = 'predicted' AND {match}) "
        f"ON CONFLICT DO NOTHING",
        (run,),
    ).rowcount
    return updated + inserted


def write_cell_predictions(
    conn: psycopg.Connection,
    spec: CellSpec,
    run: int,
    predictions: Iterable[Sequence[Any]],
) -> int:
    """Write (key..., value, confidence) predictions into roar.<table>; return how many cells were written.

    Observations always win: a cell that has an observation at write time is
    skipped; a NULL request row is filled in place (the first one of its cell,
    other requests of the same cell are merged into it); otherwise the cell's
    predicted row is inserted or updated, and only while it is still a
    prediction. The caller commits.
    """
    keys = ", ".join(spec.keys)
    conn.execute(
        f"CREATE TEMP TABLE roar_prediction ({', '.join(f'{k} text' for k in spec.keys)}, "
        f"value {spec.value_type}, confidence real) ON COMMIT DROP"
    )
    with conn.cursor().copy(f"COPY roar_prediction ({keys}, value, confidence) FROM STDIN") as copy:
        for row in predictions:
            copy.write_row(row)
    table = f"roar.{spec.table}"
    observed = f"o.source <> 'predicted' AND o.{spec.value} IS NOT NULL"
    # 1. observations win: drop predictions for observed cells, and stale predicted rows of those cells
    conn.execute(f"DELETE FROM roar_prediction p USING {table} o WHERE {_match(spec, 'o', 'p')} AND {observed}")
    conn.execute(
        f"DELETE FROM {table} t USING {table} o WHERE t.source = 'predicted' AND {_match(spec, 't', 'o')} "
        f"AND {observed}"
    )
    # 2. NULL request rows: the first of each cell takes the prediction in place
    conn.execute(
        f"CREATE TEMP TABLE roar_fill ON COMMIT DROP AS "
        f"SELECT DISTINCT ON ({', '.join(f'o.{k}' for k in spec.keys)}) o.id, p.value, p.confidence, "
        f"{', '.join(f'o.{k}' for k in spec.keys)} "
        f"FROM roar_prediction p JOIN {table} o ON {_match(spec, 'o', 'p')} "
        f"WHERE o.{spec.value} IS NULL AND o.source <> 'predicted' "
        f"ORDER BY {', '.join(f'o.{k}' for k in spec.keys)}, o.id"
    )
    conn.execute(
        f"DELETE FROM {table} t USING roar_fill f WHERE {_match(spec, 't', 'f')} AND t.id <> f.id "
        f"AND (t.source = 'predicted' OR t.{spec.value} IS NULL)"
    )
    filled = conn.execute(
        f"UPDATE {table} t SET {spec.value} = f.value, confidence = f.confidence, source = 'predicted', "
        f"model_run = %s FROM roar_fill f WHERE t.id = f.id AND t.{spec.value} IS NULL",
        (run,),
    ).rowcount
    # 3. every other cell: its predicted row, updated only where it changed, or inserted
    pending = f"NOT EXISTS (SELECT 1 FROM roar_fill f WHERE {_match(spec, 'f', 'p')})"
    written = _refresh_predicted_rows(
        conn,
        table=table,
        match=_match(spec, "t", "p"),
        pending=pending,
        keys=spec.keys,
        values={spec.value: "value"},
        run=run,
    )
    return filled + written


def write_feature_predictions(
    conn: psycopg.Connection, run: int, predictions: Iterable[tuple[str, str, bool | None, float | None, float]]
) -> int:
    """(object, feature, relation, value, confidence) into roar.object_feature, with the same guards."""
    conn.execute(
        "CREATE TEMP TABLE roar_prediction (object text, feature text, relation boolean, value double precision, "
        "confidence real) ON COMMIT DROP"
    )
    with conn.cursor().copy("COPY roar_prediction FROM STDIN") as copy:
        for row in predictions:
            copy.write_row(row)
    observed = "o.source <> 'predicted' AND (o.relation IS NOT NULL OR o.value IS NOT NULL)"
    conn.execute(
        f"DELETE FROM roar_prediction p USING roar.object_feature o "
        f"WHERE o.object = p.object AND o.feature = p.feature AND {observed}"
    )
    conn.execute(
        f"DELETE FROM roar.object_feature t USING roar.object_feature o WHERE t.source = 'predicted' "
        f"AND t.object = o.object AND t.feature = o.feature AND {observed}"
    )
    conn.execute(
        "CREATE TEMP TABLE roar_fill ON COMMIT DROP AS SELECT DISTINCT ON (o.object, o.feature) o.id, p.* "
        "FROM roar_prediction p JOIN roar.object_feature o ON o.object = p.object AND o.feature = p.feature "
        "WHERE o.relation IS NULL AND o.value IS NULL AND o.source <> 'predicted' ORDER BY o.object, o.feature, o.id"
    )
    conn.execute(
        "DELETE FROM roar.object_feature t USING roar_fill f WHERE t.object = f.object AND t.feature = f.feature "
        "AND t.id <> f.id AND (t.source = 'predicted' OR (t.relation IS NULL AND t.value IS NULL))"
    )
    filled = conn.execute(
        "UPDATE roar.object_feature t SET relation = f.relation, value = f.value, confidence = f.confidence, "
        "source = 'predicted', model_run = %s FROM roar_fill f "
        "WHERE t.id = f.id AND t.relation IS NULL AND t.value IS NULL",
        (run,),
    ).rowcount
    written = _refresh_predicted_rows(
        conn,
        table="roar.object_feature",
        match="t.object = p.object AND t.feature = p.feature",
        pending="NOT EXISTS (SELECT 1 FROM roar_fill f WHERE f.object = p.object AND f.feature = p.feature)",
        keys=("object", "feature"),
        values={"relation": "relation", "value": "value"},
        run=run,
    )
    return filled + written


def write_watched_predictions(
    conn: psycopg.Connection,
    table_name: str,
    description: dict[str, Any],
    run: int,
    predictions: Iterable[tuple[dict, str, Any, float]],
) -> int:
    """(row key, column, value, confidence) into a watched table, guarded per cell.

    A cell is written only while it is NULL or still holds the value ROAR
    wrote there last (recorded in roar.cell_prediction); a different value is
    a client's observation and is never overwritten.
    """
    conn.execute(
        "CREATE TEMP TABLE roar_prediction (row_key jsonb, column_name text, value jsonb, confidence real) "
        "ON COMMIT DROP"
    )
    with conn.cursor().copy("COPY roar_prediction FROM STDIN") as copy:
        for key, column, value, confidence in predictions:
            copy.write_row((json.dumps(key, default=str), column, json.dumps(value, default=str), confidence))
    keys, types = description["keys"], description["types"]
    match = " AND ".join(
        f"t.{sql.Identifier(k).as_string(conn)} = (p.row_key ->> {sql.Literal(k).as_string(conn)})::{types[k]}"
        for k in keys
    )
    literal = sql.Literal(table_name).as_string(conn)
    written = 0
    for column in description["values"]:
        ident = sql.Identifier(column).as_string(conn)
        written += conn.execute(
            f"UPDATE {table_name} t SET {ident} = (p.value #>> '{{}}')::{types[column]} "
            f"FROM roar_prediction p WHERE p.column_name = %s AND {match} AND (t.{ident} IS NULL OR EXISTS ("
            f"SELECT 1 FROM roar.cell_prediction c WHERE c.table_name = {literal} AND c.row_key = p.row_key "
            f"AND c.column_name = p.column_name AND c.value = to_jsonb(t.{ident})))",
            (column,),
        ).rowcount
    conn.execute(
        f"INSERT INTO roar.cell_prediction (table_name, row_key, column_name, value, confidence, model_run) "
        f"SELECT {literal}, row_key, column_name, value, confidence, %s FROM roar_prediction "
        f"ON CONFLICT (table_name, row_key, column_name) DO UPDATE SET value = EXCLUDED.value, "
        f"confidence = EXCLUDED.confidence, model_run = EXCLUDED.model_run, written_at = now()",
        (run,),
    )
    return written


def forget_overwritten_cells(conn: psycopg.Connection, table_name: str, overwritten: list[tuple[dict, str]]) -> None:
    """Drop provenance of cells a client has overwritten since ROAR wrote them (they are observations now)."""
    for key, column in overwritten:
        conn.execute(
            "DELETE FROM roar.cell_prediction WHERE table_name = %s AND row_key = %s AND column_name = %s",
            (table_name, json.dumps(key, default=str), column),
        )


def finish_write(
    conn: psycopg.Connection, table_name: str, snapshot: Snapshot, run: int, suggestions: list[tuple[dict, Any, float]]
) -> int:
    """Mark the outbox entries the snapshot saw as processed, store suggestions, move the job on.

    Returns how many outbox entries were marked. The caller commits.
    """
    marked = mark_processed(conn, table_name, snapshot, run)
    if suggestions:
        with conn.cursor().copy(
            "COPY roar.suggestion_entry (table_name, model_run, rank, cell, predicted, confidence) FROM STDIN"
        ) as copy:
            for rank, (cell, predicted, confidence) in enumerate(suggestions, start=1):
                copy.write_row(
                    (
                        table_name,
                        run,
                        rank,
                        json.dumps(cell, default=str),
                        json.dumps(predicted, default=str),
                        confidence,
                    )
                )
    conn.execute("UPDATE roar.refit_job SET last_run = %s WHERE table_name = %s", (run, table_name))
    return marked


def mark_processed(conn: psycopg.Connection, table_name: str, snapshot: Snapshot, run: int) -> int:
    """Mark exactly the outbox entries the snapshot could see: a late commit stays pending."""
    return conn.execute(
        "UPDATE roar.change SET processed_run = %s WHERE table_name = %s AND processed_run IS NULL "
        "AND pg_visible_in_snapshot(txid, %s::pg_snapshot)",
        (run, table_name, snapshot.pg_snapshot),
    ).rowcount


def prune_outbox(conn: psycopg.Connection, keep_seconds: float = 3600.0) -> int:
    """Delete processed outbox entries older than ``keep_seconds`` (they were kept for inspection)."""
    removed = conn.execute(
        "DELETE FROM roar.change WHERE processed_run IS NOT NULL AND created_at < now() - make_interval(secs => %s)",
        (keep_seconds,),
    ).rowcount
    conn.commit()
    return removed
