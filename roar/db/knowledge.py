"""Read-side summaries of ROAR's knowledge tables (``roar status``) and exports."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import psycopg
from psycopg import sql

# value column of each knowledge table: NULL there means "to be predicted"
KNOWLEDGE_TABLES: dict[str, str] = {
    "action_object": "relation",
    "object_feature": "coalesce(relation::text, value::text)",
    "interaction": "effect",
}


@dataclass(frozen=True)
class TableCounts:
    table: str
    observed: int
    predicted: int
    missing: int


def table_counts(conn: psycopg.Connection) -> list[TableCounts]:
    """Observed, predicted and missing (NULL, not yet filled) rows per knowledge table."""
    counts = []
    for table, value in KNOWLEDGE_TABLES.items():
        query = sql.SQL(
            "SELECT count(*) FILTER (WHERE source <> 'predicted' AND {v} IS NOT NULL), "
            "count(*) FILTER (WHERE source = 'predicted'), "
            "count(*) FILTER (WHERE {v} IS NULL) FROM roar.{t}"
        ).format(v=sql.SQL(value), t=sql.Identifier(table))
        observed, predicted, missing = conn.execute(query).fetchone()
        counts.append(TableCounts(f"roar.{table}", observed, predicted, missing))
    return counts


def freshness(conn: psycopg.Connection) -> list[tuple[str, int, str | None]]:
    """(table, outbox entries not yet covered by a finished run, when that last run finished)."""
    return [
        (name, int(pending), None if finished is None else finished.isoformat(timespec="seconds"))
        for name, pending, finished in conn.execute(
            "SELECT table_name, pending_changes, last_finished_at FROM roar.freshness ORDER BY table_name"
        )
    ]


def resolve_relation(conn: psycopg.Connection, name: str) -> sql.Composable:
    """Quote a table or view name the user gave; unqualified names are looked up in roar first."""
    candidates = [name] if "." in name else [f"roar.{name}", name]
    for candidate in candidates:
        row = conn.execute(
            "SELECT n.nspname, c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
            "WHERE c.oid = to_regclass(%s)",
            (candidate,),
        ).fetchone()
        if row:
            return sql.Identifier(row[0], row[1])
    raise ValueError(f"no table or view named '{name}'")


def export_table(conn: psycopg.Connection, name: str, path: Path) -> int:
    """Write a table or view to CSV (or TSV for a .tsv file) with a header; return rows written."""
    relation = resolve_relation(conn, name)
    delimiter = "\t" if Path(path).suffix.lower() == ".tsv" else ","
    query = sql.SQL("COPY (SELECT * FROM {}) TO STDOUT WITH (FORMAT csv, HEADER, DELIMITER {})").format(
        relation, sql.Literal(delimiter)
    )
    with Path(path).open("wb") as out, conn.cursor() as cursor:
        with cursor.copy(query) as copy:
            for chunk in copy:
                out.write(chunk)
        return cursor.rowcount
