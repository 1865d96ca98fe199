"""Catalog reads: what ROAR knows, as the REST API (async) and the CLI (sync) show it.

Every query is parameterized; names are cleaned by the database's own rule
(``roar.clean_name``, in the query) so ``"Banana "`` finds ``banana``. The
API's rows come back as dicts (its connections' row factory is ``dict_row``).
A query both front ends run is written once, as a module constant.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import psycopg
from psycopg import AsyncConnection, sql
from psycopg.rows import dict_row

from roar.db.connect import one
from roar.db.spreadsheet import guarded, plain

Row = dict[str, Any]
DictConnection = AsyncConnection[Row]
"""What the API's pool hands out: autocommit connections whose rows are dicts."""
EVIDENCE_COLUMNS = "object, action, role, relation, confidence, p_true, provenance, source, model_run"


async def _all(conn: DictConnection, query: str, params: Sequence[Any] | Mapping[str, Any] = ()) -> list[Row]:
    cur = await conn.execute(query, params)
    return await cur.fetchall()


async def _one(conn: DictConnection, query: str, params: Sequence[Any] = ()) -> Row | None:
    cur = await conn.execute(query, params)
    return await cur.fetchone()


async def unknown_names(conn: DictConnection, registry: str, names: Sequence[str]) -> list[str]:
    """The names (cleaned) that are not in roar.object / roar.action, in the order given."""
    if registry not in ("object", "action"):
        raise ValueError(registry)
    rows = await _all(
        conn,
        "SELECT w.name FROM (SELECT roar.clean_name(n) AS name, min(i) AS first "
        "FROM unnest(%s::text[]) WITH ORDINALITY AS u(n, i) GROUP BY 1) w "
        f"WHERE NOT EXISTS (SELECT 1 FROM roar.{registry} r WHERE r.name = w.name) ORDER BY w.first",
        (list(names),),
    )
    return [r["name"] for r in rows]


CLEAN_NAMES = "SELECT n, roar.clean_name(n) AS cleaned FROM unnest(%s::text[]) AS n"


async def clean_names(conn: DictConnection, names: Sequence[str]) -> list[tuple[str, str | None]]:
    """(name, cleaned) by the database's rule, roar.clean_name."""
    rows = await _all(conn, CLEAN_NAMES, (list(names),))
    return [(r["n"], r["cleaned"]) for r in rows]


IDENTITY = "SELECT (pg_control_system()).system_identifier::text || '/' || current_database()"
"""Which database this is: the cluster's system identifier and the database's name (what a client can compare)."""


def database_identity(conn: psycopg.Connection) -> str:
    return str(one(conn, IDENTITY)[0])


async def health(conn: DictConnection) -> Row:
    """The migration revision and per-table freshness, in one round trip (GET /v1/health)."""
    row = await _one(
        conn,
        f"SELECT (SELECT version_num FROM alembic_version) AS version, ({IDENTITY}) AS identity, "
        "coalesce(jsonb_agg(jsonb_build_object("
        "'table_name', table_name, 'pending_changes', pending_changes, 'oldest_pending', oldest_pending, "
        "'last_run', last_run, 'last_learner', last_learner, 'last_finished_at', last_finished_at) "
        "ORDER BY table_name), '[]') AS freshness FROM roar.freshness",
    )
    assert row is not None
    return row


async def list_objects(conn: DictConnection, limit: int, offset: int) -> tuple[int, list[Row]]:
    total = await _one(conn, "SELECT count(*) AS n FROM roar.object")
    # the page first, then the counts of its objects: under Citus a subquery correlated with roar.object per row
    # is not planned, while a join on the page's names is (and stays one index range per table on one node)
    rows = await _all(
        conn,
        "WITH page AS (SELECT name, description FROM roar.object ORDER BY name LIMIT %s OFFSET %s) "
        "SELECT p.name, p.description, coalesce(a.n, 0) AS affordances, coalesce(f.n, 0) AS features FROM page p "
        "LEFT JOIN (SELECT object, count(*) AS n FROM roar.affordance WHERE object IN (SELECT name FROM page) "
        "           AND relation IS NOT NULL GROUP BY object) a ON a.object = p.name "
        "LEFT JOIN (SELECT object, count(DISTINCT feature) AS n FROM roar.object_feature "
        "           WHERE object IN (SELECT name FROM page) GROUP BY object) f ON f.object = p.name "
        "ORDER BY p.name",
        (limit, offset),
    )
    return (total or {"n": 0})["n"], rows


async def object_detail(conn: DictConnection, name: str) -> Row | None:
    found = await _one(conn, "SELECT name, description FROM roar.object WHERE name = roar.clean_name(%s)", (name,))
    if found is None:
        return None
    found["affordances"] = await _all(
        conn,
        f"SELECT {EVIDENCE_COLUMNS} FROM roar.affordance WHERE object = %s AND relation IS NOT NULL "
        "ORDER BY action, role NULLS FIRST",
        (found["name"],),
    )
    found["features"] = await _all(
        conn,
        "SELECT DISTINCT ON (feature) feature, relation, value, confidence, "
        "CASE WHEN source = 'predicted' THEN 'predicted' ELSE 'observed' END AS provenance, source, model_run "
        "FROM roar.object_feature WHERE object = %s AND (relation IS NOT NULL OR value IS NOT NULL) "
        "ORDER BY feature, (source = 'predicted'), updated_at DESC",
        (found["name"],),
    )
    return found


async def affordances(
    conn: DictConnection,
    object_name: str | None,
    action: str | None,
    role: str | None,
    no_role: bool,
    min_confidence: float,
    limit: int,
    offset: int,
) -> list[Row]:
    filters = (min_confidence, *_twice(action), *_twice(role), no_role)
    if object_name is not None:
        # one object: its cleaned name as a value, so that under Citus the query goes to the object's one shard
        # (a name computed inside the query is pruned on no shard: every worker then scored every object)
        found = await _one(conn, "SELECT roar.clean_name(%s) AS name", (object_name,))
        return await _all(
            conn,
            f"SELECT {EVIDENCE_COLUMNS} FROM roar.affordance f WHERE f.object = %s AND f.relation IS NOT NULL "
            "AND f.confidence >= %s AND (%s::text IS NULL OR f.action = roar.clean_name(%s)) "
            "AND (%s::text IS NULL OR f.role = roar.clean_name(%s)) AND (NOT %s OR f.role IS NULL) "
            "ORDER BY f.action, f.role NULLS FIRST LIMIT %s OFFSET %s",
            (found["name"] if found else None, *filters, limit, offset),
        )
    # object by object, in order, each through roar.affordance's per-object path, until the page is full: a page
    # costs about the page, where one ORDER BY over the view scored every served cell first (10⁸ at full scale)
    columns = ", ".join(f"a.{c.strip()}" for c in EVIDENCE_COLUMNS.split(","))
    return await _all(
        conn,
        f"SELECT {columns} FROM roar.object o CROSS JOIN LATERAL ("
        "SELECT * FROM roar.affordance f WHERE f.object = o.name AND f.relation IS NOT NULL AND f.confidence >= %s "
        "AND (%s::text IS NULL OR f.action = roar.clean_name(%s)) "
        "AND (%s::text IS NULL OR f.role = roar.clean_name(%s)) AND (NOT %s OR f.role IS NULL) "
        "ORDER BY f.action, f.role NULLS FIRST OFFSET 0) a "  # OFFSET 0: kept per object, not flattened
        "WHERE (%s::text IS NULL OR o.name = roar.clean_name(%s)) "
        "ORDER BY o.name, a.action, a.role NULLS FIRST LIMIT %s OFFSET %s",
        (min_confidence, *_twice(action), *_twice(role), no_role, *_twice(object_name), limit, offset),
    )


async def interactions(
    conn: DictConnection,
    action: str | None,
    object_name: str | None,
    other_object: str | None,
    limit: int,
    offset: int,
) -> list[Row]:
    """One answer per cell: an observation (the most recent) wins over the prediction."""
    return await _all(
        conn,
        "SELECT DISTINCT ON (action, object, other_object) action, object, other_object, effect, confidence, "
        "CASE WHEN source = 'predicted' THEN 'predicted' ELSE 'observed' END AS provenance, source, model_run, "
        "details FROM roar.interaction WHERE effect IS NOT NULL "
        "AND (%s::text IS NULL OR action = roar.clean_name(%s)) AND (%s::text IS NULL OR object = roar.clean_name(%s)) "
        "AND (%s::text IS NULL OR other_object = roar.clean_name(%s)) "
        "ORDER BY action, object, other_object NULLS FIRST, (source = 'predicted'), updated_at DESC "
        "LIMIT %s OFFSET %s",
        (*_twice(action), *_twice(object_name), *_twice(other_object), limit, offset),
    )


def _twice(value: str | None) -> tuple[str | None, str | None]:
    return value, value


SUGGESTIONS = (
    "SELECT table_name, model_run, rank, cell, predicted, confidence FROM roar.suggestion "
    "WHERE %(table)s::text IS NULL OR table_name = %(table)s ORDER BY table_name, rank LIMIT %(n)s"
)


async def suggestions(conn: DictConnection, table: str | None, n: int) -> list[Row]:
    return await _all(conn, SUGGESTIONS, {"table": table, "n": n})


def suggestions_of(conn: psycopg.Connection, table: str, n: int) -> list[tuple]:
    """The CLI's view of :data:`SUGGESTIONS`: (rank, cell, predicted, confidence) of one table."""
    return [(r[2], r[3], r[4], r[5]) for r in conn.execute(SUGGESTIONS, {"table": table, "n": n})]


LEARNED = "SELECT 1 FROM roar.refit_job WHERE table_name = %s"  # the tables ROAR keeps filled


def is_learned(conn: psycopg.Connection, table: str) -> bool:
    """Whether ROAR keeps ``table`` filled (the CLI's question)."""
    return conn.execute(LEARNED, (table,)).fetchone() is not None


def learned_table(conn: psycopg.Connection, name: str) -> str | None:
    """The learned table a user means: ``schema.table`` as given, else ``roar.name``, else the one ``name`` watched
    in any schema (None when ROAR keeps no such table filled, or ``name`` is ambiguous)."""
    if "." in name:
        return name if is_learned(conn, name) else None
    if is_learned(conn, f"roar.{name}"):
        return f"roar.{name}"
    found = [t for (t,) in conn.execute("SELECT table_name FROM roar.refit_job WHERE table_name LIKE %s",
                                        ("%." + name.replace("%", r"\%").replace("_", r"\_"),))]  # fmt: skip
    return found[0] if len(found) == 1 else None


def learned_tables(conn: psycopg.Connection) -> list[str]:
    return [t for (t,) in conn.execute("SELECT table_name FROM roar.refit_job ORDER BY table_name")]


async def learns(conn: DictConnection, table: str) -> bool:
    """Whether ROAR keeps ``table`` filled (the API's question)."""
    return await _one(conn, LEARNED, (table,)) is not None


async def model_runs(conn: DictConnection, table: str | None, limit: int) -> list[Row]:
    return await _all(
        conn,
        "SELECT id, table_name, learner, status, started_at, finished_at, rows_trained, cells_predicted, "
        "params, metrics FROM roar.model_run WHERE %s::text IS NULL OR table_name = %s ORDER BY id DESC LIMIT %s",
        (table, table, limit),
    )


@dataclass(frozen=True)
class KnowledgeVersion:
    """Where ``roar.affordance`` stands, as far as a cache of it needs to know."""

    committed: tuple[Any, ...]  # (newest outbox id, newest finished refit)
    running: tuple[str, ...]  # transactions in progress at this check
    late: bool  # one of the transactions in progress at the previous check has committed outbox rows since
    cacheable: bool = True  # False on a Citus coordinator: nothing read there proves that nothing changed


async def knowledge_version(conn: DictConnection, running_before: Sequence[str]) -> KnowledgeVersion:
    """Read the version, given the transactions that were in progress at the previous check.

    A client write adds outbox rows (``roar.change``) and a finished refit moves
    ``refit_job.last_run``, so a new commit moves ``committed`` -- except when a
    transaction took its outbox ids before another one and commits after it.
    That transaction was in progress at the previous check, so ``late`` catches
    it. Transactions that touch no knowledge (heartbeats, autovacuum) move
    neither. One statement, one snapshot.

    Under Citus this proves nothing: the outbox is distributed, its ids come
    from each worker's own range and its transaction ids are each worker's,
    unrelated to the coordinator's snapshot. There the version is never
    cacheable, and every answer is read (one shard per object).
    """
    row = await _one(
        conn,
        "SELECT (SELECT max(id) FROM roar.change) AS change, (SELECT max(last_run) FROM roar.refit_job) AS run, "
        "ARRAY(SELECT x::text FROM pg_snapshot_xip(pg_current_snapshot()) AS x) AS running, "
        "EXISTS (SELECT 1 FROM roar.change WHERE txid = ANY(%s::text[]::xid8[])) AS late, "
        "NOT EXISTS (SELECT 1 FROM pg_extension WHERE extname = 'citus') AS cacheable",
        (list(running_before),),
    )
    assert row is not None
    return KnowledgeVersion(committed=(row["change"], row["run"]), running=tuple(row["running"]), late=row["late"],
                            cacheable=row["cacheable"])  # fmt: skip


CELLS_OF_OBJECTS = f"SELECT {EVIDENCE_COLUMNS} FROM roar.affordance WHERE object = ANY(%s) AND p_true IS NOT NULL"
ACTION_ROLES = "SELECT name, roles FROM roar.action"
ALL_OBJECTS = "SELECT name FROM roar.object ORDER BY name"


async def cells_of_objects(conn: DictConnection, objects: Sequence[str]) -> list[Row]:
    """Every consolidated affordance cell (roar.affordance) of the given objects."""
    return await _all(conn, CELLS_OF_OBJECTS, (list(objects),))


async def all_action_roles(conn: DictConnection) -> dict[str, list[str]]:
    return {r["name"]: list(r["roles"]) for r in await _all(conn, ACTION_ROLES)}


async def all_objects(conn: DictConnection) -> list[str]:
    return [r["name"] for r in await _all(conn, ALL_OBJECTS)]


class ReplacementReads:
    """The reads of a replacement query on a plain (sync) connection: what the planner's adapter asks in-process.

    The same statements as the API's async reads above, so both answer from the same SQL.
    """

    def __init__(self, conn: psycopg.Connection) -> None:
        self.conn = conn

    def _rows(self, query: str, params: Sequence[Any] = ()) -> list[Row]:
        with self.conn.cursor(row_factory=dict_row) as cur:
            return cur.execute(query, params).fetchall()

    def clean(self, names: Sequence[str]) -> dict[str, str | None]:
        return {r["n"]: r["cleaned"] for r in self._rows(CLEAN_NAMES, (list(names),))}

    def known_objects(self) -> set[str]:
        return {r["name"] for r in self._rows(ALL_OBJECTS)}

    def action_roles(self) -> dict[str, list[str]]:
        return {r["name"]: list(r["roles"]) for r in self._rows(ACTION_ROLES)}

    def cells_of_objects(self, objects: Sequence[str]) -> list[Row]:
        return self._rows(CELLS_OF_OBJECTS, (list(objects),))

    def end(self) -> None:
        """End the read transaction, so that the next query sees what was committed since."""
        self.conn.rollback()


# ------------------------------------------------------------------ the CLI's summaries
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
        observed, predicted, missing = one(conn, query)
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


def running_refits(conn: psycopg.Connection) -> dict[str, str]:
    """Tables a refit is running on now, with when it started: a long one (minutes on a large table) shows."""
    return {
        table: started.isoformat(timespec="seconds")
        for table, started in conn.execute(
            "SELECT table_name, min(started_at) FROM roar.model_run WHERE status = 'running' GROUP BY table_name "
            "ORDER BY table_name"
        )
    }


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


def export_table(conn: psycopg.Connection, name: str, path: Path, observed_only: bool = False) -> int:
    """Write a table or view to CSV (or TSV for a .tsv file) with a header; return rows written.

    ``observed_only`` leaves out predicted rows and the columns only the
    database sets (id, model_run, created_at, updated_at): what `roar import`
    takes back. The file appears only when the export succeeded. A text cell
    a spreadsheet would read as a formula is written with a ``'`` in front
    (:mod:`roar.db.spreadsheet`; `roar import` takes it off).
    """
    relation = resolve_relation(conn, name)
    delimiter = "\t" if Path(path).suffix.lower() == ".tsv" else ","
    columns = _columns(conn, relation)
    where = sql.SQL("")
    if observed_only:
        if relation.as_string(conn).replace('"', "") not in {f"roar.{t}" for t in KNOWLEDGE_TABLES}:
            tables = ", ".join(f"roar.{t}" for t in KNOWLEDGE_TABLES)
            raise ValueError(f"--observed-only is for the tables `roar import` takes back: {tables}")
        columns = [c for c in columns if c not in BOOKKEEPING]
        where = sql.SQL(" WHERE source <> 'predicted'")
    text = set(_text_columns(conn, relation))
    select = sql.SQL("SELECT {} FROM {}{}").format(
        sql.SQL(", ").join(guarded(c) if c in text else plain(c) for c in columns), relation, where
    )
    query = sql.SQL("COPY ({}) TO STDOUT WITH (FORMAT csv, HEADER, DELIMITER {})").format(
        select, sql.Literal(delimiter)
    )
    target = Path(os.path.realpath(path))  # through a symlink to the file it names
    if target.exists() and not target.is_file():  # a FIFO, /dev/stdout: written to as it is, never replaced
        with target.open("wb") as out:
            return _copy_out(conn, query, out)
    # a file of its own name per export, renamed over the target when complete: a failed or concurrent export
    # never leaves a half-written or interleaved file
    handle, partial = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".partial")
    try:
        with os.fdopen(handle, "wb") as out:
            rows = _copy_out(conn, query, out)
        os.chmod(partial, target.stat().st_mode & 0o777 if target.exists() else 0o666 & ~_umask())
        os.replace(partial, target)
        return rows
    finally:
        Path(partial).unlink(missing_ok=True)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


def _copy_out(conn: psycopg.Connection, query: sql.Composed, out: BinaryIO) -> int:
    with conn.cursor() as cursor:
        with cursor.copy(query) as copy:
            for chunk in copy:
                out.write(chunk)
        return cursor.rowcount


BOOKKEEPING = ("id", "model_run", "created_at", "updated_at")  # set by the database, never imported


def _columns(conn: psycopg.Connection, relation: sql.Composable) -> list[str]:
    cursor = conn.execute(sql.SQL("SELECT * FROM {} LIMIT 0").format(relation))
    return [c.name for c in cursor.description or ()]


def _text_columns(conn: psycopg.Connection, relation: sql.Composable) -> list[str]:
    """Columns of a string or enum type (domains over them too: they share their type's category)."""
    rows = conn.execute(
        "SELECT a.attname FROM pg_attribute a JOIN pg_type t ON t.oid = a.atttypid WHERE a.attrelid = %s::regclass "
        "AND a.attnum > 0 AND NOT a.attisdropped AND t.typcategory IN ('S', 'E')",
        (relation.as_string(conn),),
    )
    return [name for (name,) in rows]


def recent_runs(conn: psycopg.Connection, table: str | None, limit: int) -> list[tuple]:
    """(id, table, learner, status, finished_at, rows_trained, cells_predicted, metrics), newest first (the CLI)."""
    return conn.execute(
        "SELECT id, table_name, learner, status, finished_at, rows_trained, cells_predicted, metrics "
        "FROM roar.model_run WHERE %(table)s::text IS NULL OR table_name = %(table)s ORDER BY id DESC LIMIT %(n)s",
        {"table": table, "n": limit},
    ).fetchall()


def held_out_at(conn: psycopg.Connection, table: str, block: str | None, confidence: float) -> str | None:
    """How often the latest run's held-out cells near ``confidence`` were right, for a person reading a prediction.

    From the reliability bins of the newest finished run of ``table`` (``block``: a matrix of it, e.g. "stack"):
    "71 % right at 0.6–0.7 (n = 14)". None when the run recorded no such bin.
    """
    row = conn.execute(
        "SELECT metrics FROM roar.model_run WHERE table_name = %s AND status = 'finished' ORDER BY id DESC LIMIT 1",
        (table,),
    ).fetchone()
    conn.rollback()
    if row is None:
        return None
    metrics = row[0].get(block, {}) if block else row[0]
    for lower, cells, _, accuracy in metrics.get("reliability") or []:
        if lower <= confidence < lower + 0.1 or (confidence >= 1.0 and lower >= 0.9):
            return f"held-out: {100 * accuracy:.0f} % right at {lower:.1f}–{lower + 0.1:.1f} (n = {cells})"
    return None
