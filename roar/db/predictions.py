"""SQL of guarded writes: the learner's predictions go in, and never over an observation.

One algorithm for every knowledge table (:func:`write`), one for watched
tables (:func:`write_watched`), both in the caller's transaction together
with :func:`finish_write`, which marks exactly the outbox entries the
training snapshot saw, stores the suggestions and moves the job on:

1. cells that have an observation at write time are skipped, and stale
   predictions of such cells are removed — **an observation is never
   overwritten**;
2. a NULL row a client inserted ("please predict this") is filled in place
   (the first one of its cell; other requests of the same cell are merged
   into it);
3. every other cell gets its one predicted row, inserted, or updated only
   while it is still a prediction and only where it changed.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import psycopg

from roar import tables
from roar.db.connect import reset_settings, scalar
from roar.db.snapshots import Snapshot, WatchedTable
from roar.tables import TableSpec

# A prediction whose value is unchanged and whose confidence moved less than this is left as it is:
# rewriting it would cost two row-trigger calls per cell per refit for no visible difference.
CONFIDENCE_RESOLUTION = 0.01

# The learner's temporary tables, named in pg_temp explicitly and under a prefix of their own. A client's code
# never runs in a session that writes knowledge tables, and where it does run (a watched table's fill, in a
# session of its own: roar.db.connect.isolated) these are created before it runs, so a table a client's
# trigger plants can neither take their place nor make their creation fail.
PREDICTIONS = "pg_temp.roar_learner_prediction"
FILL = "pg_temp.roar_learner_fill"
NEW = "pg_temp.roar_learner_new"
KNOWN = "pg_temp.roar_learner_known"


@dataclass(frozen=True)
class CellTable:
    """How a knowledge table stores a cell: its key columns and its value column(s) with their SQL types."""

    table: str
    keys: tuple[str, ...]
    values: tuple[tuple[str, str], ...]

    def match(self, left: str, right: str) -> str:
        """Join on the cell key; NULL-able keys compare through coalesce so the join can hash.

        ``object`` is never NULL and compares as it is: under Citus it is the distribution column, and a join of
        two shards of the table is planned only on the plain column.
        """
        return " AND ".join(
            f"{left}.{k} = {right}.{k}" if k == "object" else f"coalesce({left}.{k}, '') = coalesce({right}.{k}, '')"
            for k in self.keys
        )

    def has_value(self, alias: str) -> str:
        return "(" + " OR ".join(f"{alias}.{column} IS NOT NULL" for column, _ in self.values) + ")"

    @classmethod
    def of(cls, spec: TableSpec) -> CellTable:
        """The cells of a kind of knowledge table, as its :class:`~roar.tables.TableSpec` describes them."""
        return cls(spec.table, spec.key_names, tuple((c.name, c.sql) for c in spec.values))


ACTION_OBJECT = CellTable.of(tables.ACTION_OBJECT)
INTERACTION = CellTable.of(tables.INTERACTION)
OBJECT_FEATURE = CellTable.of(tables.OBJECT_FEATURE)


@contextmanager
def _hash_joins(conn: psycopg.Connection) -> Iterator[None]:
    """Bulk joins of the predictions with their table, planned without nested loops.

    The table's statistics lag behind refits (autovacuum analyses it later, and the learner may not ANALYZE
    a table it does not own), so right after the first fill the planner still believed there was about one
    predicted row and chose a nested-loop anti-join: 70 s for 57,000 predictions against 1,050,000 rows,
    0.1 s as a hash join.
    """
    conn.execute("SET LOCAL enable_nestloop = off")
    yield  # on an error the transaction is rolled back, and SET LOCAL with it
    conn.execute("SET LOCAL enable_nestloop = on")


def write(conn: psycopg.Connection, cells: CellTable, run: int, predictions: Iterable[Sequence[Any]]) -> int:
    """Write (key..., value..., confidence) predictions; return how many cells were written. The caller commits."""
    _stage(conn, cells, predictions)
    _observations_win(conn, cells)
    filled = _fill_requests(conn, cells, run)
    updated = _update_changed(conn, cells, run)
    inserted = _insert_new(conn, cells, run)
    conn.execute(f"DROP TABLE {PREDICTIONS}, {FILL}, {NEW}")
    return filled + updated + inserted


def _stage(conn: psycopg.Connection, cells: CellTable, predictions: Iterable[Sequence[Any]]) -> None:
    keys = ", ".join(cells.keys)
    values = ", ".join(column for column, _ in cells.values)
    conn.execute(
        f"CREATE TEMP TABLE {PREDICTIONS} ({', '.join(f'{k} text' for k in cells.keys)}, "
        f"{', '.join(f'{column} {kind}' for column, kind in cells.values)}, confidence real) ON COMMIT DROP"
    )
    with conn.cursor().copy(f"COPY {PREDICTIONS} ({keys}, {values}, confidence) FROM STDIN") as copy:
        for row in predictions:
            copy.write_row(row)
    # a temporary table has no statistics until analysed: without them the joins below against a table of a
    # million rows were planned as nested loops (5.8 s for 50,000 predictions instead of a fraction of it)
    conn.execute(f"ANALYZE {PREDICTIONS}")


def _observations_win(conn: psycopg.Connection, cells: CellTable) -> None:
    """1. Drop predictions for observed cells, and stale predicted rows of those cells."""
    table = cells.table
    observed = f"o.source <> 'predicted' AND {cells.has_value('o')}"
    with _hash_joins(conn):
        conn.execute(f"DELETE FROM {PREDICTIONS} p USING {table} o WHERE {cells.match('o', 'p')} AND {observed}")
        conn.execute(
            f"DELETE FROM {table} t USING {table} o WHERE t.source = 'predicted' AND {cells.match('t', 'o')} "
            f"AND {observed}"
        )


def _fill_requests(conn: psycopg.Connection, cells: CellTable, run: int) -> int:
    """2. NULL request rows: the first of each cell takes the prediction in place; its cell is then done."""
    table = cells.table
    conn.execute(
        f"CREATE TEMP TABLE {FILL} ON COMMIT DROP AS "
        f"SELECT DISTINCT ON ({', '.join(f'o.{k}' for k in cells.keys)}) o.id, "
        f"{', '.join(f'p.{column}' for column, _ in cells.values)}, p.confidence, "
        f"{', '.join(f'o.{k}' for k in cells.keys)} "
        f"FROM {PREDICTIONS} p JOIN {table} o ON {cells.match('o', 'p')} "
        f"WHERE NOT {cells.has_value('o')} AND o.source <> 'predicted' "
        f"ORDER BY {', '.join(f'o.{k}' for k in cells.keys)}, o.id"
    )
    conn.execute(f"ANALYZE {FILL}")
    conn.execute(
        f"DELETE FROM {table} t USING {FILL} f WHERE {cells.match('t', 'f')} AND t.id <> f.id "
        f"AND (t.source = 'predicted' OR NOT {cells.has_value('t')})"
    )
    assignments = ", ".join(f"{column} = f.{column}" for column, _ in cells.values)
    filled = conn.execute(
        f"UPDATE {table} t SET {assignments}, confidence = f.confidence, source = 'predicted', model_run = %s "
        f"FROM {FILL} f WHERE t.object = f.object AND t.id = f.id AND NOT {cells.has_value('t')}",
        (run,),
    ).rowcount
    # the filled cells leave the staged predictions (local tables both: under Citus a distributed statement may
    # not correlate a subquery with a coordinator table)
    conn.execute(f"DELETE FROM {PREDICTIONS} p USING {FILL} f WHERE {cells.match('f', 'p')}")
    return int(filled)


def _update_changed(conn: psycopg.Connection, cells: CellTable, run: int) -> int:
    """3a. Every other cell's predicted row, updated only where it changed; such an in-place update skips the row
    validation (migration 0012), so it sets updated_at itself."""
    changed = " OR ".join(f"t.{column} IS DISTINCT FROM p.{column}" for column, _ in cells.values)
    assignments = ", ".join(f"{column} = p.{column}" for column, _ in cells.values)
    with _hash_joins(conn):
        return int(conn.execute(
            f"UPDATE {cells.table} t SET {assignments}, confidence = p.confidence, model_run = %s, updated_at = now() "
            f"FROM {PREDICTIONS} p WHERE t.source = 'predicted' AND {cells.match('t', 'p')} "
            f"AND ({changed} OR t.confidence IS NULL OR abs(t.confidence - p.confidence) >= %s)",
            (run, CONFIDENCE_RESOLUTION),
        ).rowcount)  # fmt: skip


def _insert_new(conn: psycopg.Connection, cells: CellTable, run: int) -> int:
    """3b. The cells with no predicted row yet: inserted, through the row validation (planned as usual).

    One path per engine for finding them. On one PostgreSQL, an anti-join of the staged predictions with the
    table. Under Citus a coordinator table cannot be correlated with a distributed one, so the cells that have a
    predicted row are fetched first (a join, which Citus runs on the shards with the staged rows sent along) and
    the rest is computed on the coordinator.
    """
    table = cells.table
    with _hash_joins(conn):
        if scalar(conn, "SELECT EXISTS (SELECT 1 FROM pg_extension WHERE extname = 'citus')"):
            conn.execute(
                f"CREATE TEMP TABLE {KNOWN} ON COMMIT DROP AS SELECT {', '.join(f'p.{k}' for k in cells.keys)} "
                f"FROM {PREDICTIONS} p JOIN {table} t ON {cells.match('t', 'p')} WHERE t.source = 'predicted'"
            )
            existing = f"SELECT 1 FROM {KNOWN} t WHERE {cells.match('t', 'p')}"
        else:
            existing = f"SELECT 1 FROM {table} t WHERE t.source = 'predicted' AND {cells.match('t', 'p')}"
        conn.execute(f"CREATE TEMP TABLE {NEW} ON COMMIT DROP AS SELECT p.* FROM {PREDICTIONS} p "
                     f"WHERE NOT EXISTS ({existing})")  # fmt: skip
    keys = ", ".join(cells.keys)
    values = ", ".join(column for column, _ in cells.values)
    return int(conn.execute(
        f"INSERT INTO {table} ({keys}, {values}, confidence, source, model_run) "
        f"SELECT {keys}, {values}, confidence, 'predicted', %s FROM {NEW} ON CONFLICT DO NOTHING",
        (run,),
    ).rowcount)  # fmt: skip


def write_watched(
    conn: psycopg.Connection, table: WatchedTable, run: int, predictions: Iterable[tuple[dict, str, Any, float]]
) -> int:
    """(row key, column, value, confidence) into a watched table, guarded per cell; the provenance with them.

    The table itself is written by ``roar.fill_watched`` as ``roar_filler``
    (the learner has no right on a user's table, so the owner's triggers
    cannot act with the learner's): a cell only while it is NULL or still
    holds the value ROAR wrote there last; a different value is a client's
    observation and is never overwritten.

    The owner's triggers run in this session: ``conn`` is one of its own
    (:func:`roar.db.connect.isolated`), the learner's temporary table is made
    before they run, and the settings they changed are reset before the
    learner's own statements go on.
    """
    cells = [(key, column, value, confidence) for key, column, value, confidence in predictions]
    conn.execute(
        f"CREATE TEMP TABLE {PREDICTIONS} (row_key jsonb, column_name text, value jsonb, confidence real) "
        "ON COMMIT DROP"
    )
    with conn.cursor().copy(f"COPY {PREDICTIONS} FROM STDIN") as copy:
        for key, column, value, confidence in cells:
            copy.write_row((json.dumps(key, default=str), column, json.dumps(value, default=str), confidence))
    payload = [{"row_key": key, "column_name": column, "value": value} for key, column, value, _ in cells]
    written = scalar(
        conn, "SELECT roar.fill_watched(%s::oid::regclass, %s::jsonb)", (table.oid, json.dumps(payload, default=str))
    )
    reset_settings(conn)  # the table owner's code ran inside: a plain SET there outlives the function
    conn.execute(
        # EXCLUDED.written_at (the default, now()) rather than now(): Citus wants DO UPDATE SET free of STABLE calls
        "INSERT INTO roar.cell_prediction (table_name, row_key, column_name, value, confidence, model_run) "
        f"SELECT %s, row_key, column_name, value, confidence, %s FROM {PREDICTIONS} "
        "ON CONFLICT (table_name, row_key, column_name) DO UPDATE SET value = EXCLUDED.value, "
        "confidence = EXCLUDED.confidence, model_run = EXCLUDED.model_run, written_at = EXCLUDED.written_at",
        (table.name, run),
    )
    conn.execute(f"DROP TABLE {PREDICTIONS}")
    return int(written)


def forget_overwritten(conn: psycopg.Connection, table: WatchedTable, overwritten: list[tuple[dict, str]]) -> None:
    """Drop provenance of cells a client has overwritten since ROAR wrote them (they are observations now)."""
    for key, column in overwritten:
        conn.execute(
            "DELETE FROM roar.cell_prediction WHERE table_name = %s AND row_key = %s AND column_name = %s",
            (table.name, json.dumps(key, default=str), column),
        )


def finish_write(
    conn: psycopg.Connection, snapshot: Snapshot, run: int, suggestions: list[tuple[dict, Any, float]]
) -> int:
    """Mark the outbox entries the snapshot saw as processed, store suggestions, move the job on.

    Returns how many outbox entries were marked. The caller commits.
    """
    marked = mark_processed(conn, snapshot.table_name, snapshot.changes, run)
    if suggestions:
        with conn.cursor().copy(
            "COPY roar.suggestion_entry (table_name, model_run, rank, cell, predicted, confidence) FROM STDIN"
        ) as copy:
            for rank, (cell, predicted, confidence) in enumerate(suggestions, start=1):
                copy.write_row((snapshot.table_name, run, rank, json.dumps(cell, default=str),
                                json.dumps(predicted, default=str), confidence))  # fmt: skip
    conn.execute("UPDATE roar.refit_job SET last_run = %s WHERE table_name = %s", (run, snapshot.table_name))
    return marked


def mark_processed(conn: psycopg.Connection, table_name: str, changes: Sequence[int] | None, run: int) -> int:
    """Mark exactly the outbox entries the snapshot saw (a late commit stays pending); every committed one when
    there is no snapshot (``changes`` None)."""
    return conn.execute(
        "UPDATE roar.change SET processed_run = %s WHERE table_name = %s AND processed_run IS NULL "
        "AND (%s::bigint[] IS NULL OR id = ANY(%s::bigint[]))",
        (run, table_name, None if changes is None else list(changes), None if changes is None else list(changes)),
    ).rowcount
