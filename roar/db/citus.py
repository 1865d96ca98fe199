"""Which constructs of ROAR's schema Citus refuses, for a placement of its tables (docs/scaling.md).

A check of the catalogue of one PostgreSQL (no Citus needed) against the
rules Citus enforces once a table is distributed, so that a new table,
constraint or trigger meets them before it meets a cluster. Every rule was
first written from Citus's documentation and source
(``src/backend/distributed/commands/foreign_constraint.c``,
``commands/trigger.c``); each finding it reports is now one a real Citus 14
refuses (``tests/citus/test_static_check.py`` shows each of them refused by
the engine, and the same tables accepted once they are gone):

* a PRIMARY KEY, UNIQUE or EXCLUDE constraint, or a unique index, of a
  distributed table must include the distribution column ("Distributed
  relations cannot have UNIQUE, EXCLUDE, or PRIMARY KEY constraints that do
  not include the partition column");
* the distribution column must be NOT NULL ("cannot perform an INSERT with
  NULL in the partition column");
* foreign keys: a distributed table may reference a reference table, or a
  co-located distributed table on the distribution column at the same
  position; a reference table or a coordinator-local table may not
  reference a distributed one, and a distributed table may not reference a
  local one; when the referencing columns include the distribution column,
  ON UPDATE CASCADE / SET NULL / SET DEFAULT and ON DELETE SET NULL / SET
  DEFAULT are refused; a reference table may reference a coordinator-local
  (citus local) table only with NO ACTION or RESTRICT;
* triggers on distributed and on reference tables are refused unless
  ``citus.enable_unsafe_triggers`` is on (ROAR's distribution turns it on;
  triggers on citus local tables are always allowed);
* a view with INSTEAD OF triggers over a distributed or reference table
  takes INSERTs, but Citus cannot run an UPDATE or DELETE through it;
* a distributed table needs a primary key or a replica identity: a shard
  move (``citus_rebalance_start``, adding a worker) copies it by logical
  replication, and Citus refuses that for a table without one (a reference
  table too, when it is copied to a new worker: tests/citus/test_rebalance.py).

What it cannot see is what only a running cluster shows (docs/scaling.md
lists what ``tests/citus`` found: roles, propagation, the outbox on the
shards, two-phase commits and NOTIFY, ...). An earlier rule, "identity and
serial columns must be bigint", is gone: Citus accepted integer ones for
writes through the coordinator.

    python -m roar.db.citus     # the findings for the configured database
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import psycopg

from roar.tables import SPECS

Placement = Literal["distributed", "reference", "local"]


@dataclass(frozen=True)
class Place:
    """Where a table goes: distributed by a column, replicated to every node, or on the coordinator only."""

    kind: Placement
    column: str | None = None  # the distribution column of a distributed table


DISTRIBUTED_BY_OBJECT = Place("distributed", "object")
REFERENCE = Place("reference")
LOCAL = Place("local")

PLAN: dict[str, Place] = {
    # the knowledge tables (roar.tables): every row is about one object, and a refit or a read of one object
    # stays on one shard
    **{spec.table: Place("distributed", spec.distribution) for spec in SPECS.values()},
    # registries: small, read by every write's checks, joined with every knowledge row
    "roar.object": REFERENCE,
    "roar.action": REFERENCE,
    "roar.feature": REFERENCE,
    "roar.predicate": REFERENCE,
    # referenced by the knowledge tables' model_run column, so it must be on every node
    "roar.model_run": REFERENCE,
    "roar.suggestion_entry": REFERENCE,
    # the learning loop's own bookkeeping and the API's keys: one writer (the coordinator), claimed with
    # FOR UPDATE SKIP LOCKED, compared with coordinator snapshots
    # the outbox beside the knowledge it records: a shard's trigger can write only shards of its own worker
    "roar.change": DISTRIBUTED_BY_OBJECT,
    "roar.refit_job": LOCAL,
    "roar.api_key": LOCAL,
    "roar.watched_table": LOCAL,
    "roar.cell_prediction": LOCAL,
    # the served affordance model (migration 0010): an object's factor beside its knowledge rows, so a served
    # prediction is one shard-local lookup and dot product; the per-(action, role) factors and the model's one
    # row are small and read by every served prediction, so on every node
    "roar.affordance_object_factor": DISTRIBUTED_BY_OBJECT,
    "roar.affordance_column_factor": REFERENCE,
    "roar.affordance_model": REFERENCE,
    # the execution log (migration 0011): written by clients through the coordinator, read by roar status
    "roar.execution_step": LOCAL,
    "roar.tower_context": LOCAL,  # beside the execution_step rows it belongs to (a foreign key)
    # the taxonomy (migration 0015), on every node: the refit reads the closure (roar.object_category_closure), a
    # recursive CTE, which a running Citus refused over a distributed table ("recursive CTEs are only supported
    # when they contain a filter on the distribution column"); over reference tables it runs on one node
    "roar.object_category": REFERENCE,
    "roar.category_parent": REFERENCE,
    "roar.role_category": REFERENCE,
}
"""The placement docs/scaling.md proposes. A new table of the schema must be added here (the test says so)."""

SCHEMAS = ("roar", "public")


@dataclass(frozen=True)
class Finding:
    rule: str  # unplaced, unique, not-null, foreign-key, trigger, view, replica-identity
    where: str  # the table, constraint, trigger or view
    detail: str

    def __str__(self) -> str:
        return f"[{self.rule}] {self.where}: {self.detail}"


def _tables(conn: psycopg.Connection, schemas: tuple[str, ...]) -> list[str]:
    rows = conn.execute(
        "SELECT format('%%s.%%s', n.nspname, c.relname) FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
        "WHERE c.relkind IN ('r', 'p') AND NOT c.relispartition AND n.nspname = ANY(%s) "
        "AND c.relname <> 'alembic_version' ORDER BY 1",
        (list(schemas),),
    ).fetchall()
    return [name for (name,) in rows]


def findings(
    conn: psycopg.Connection, plan: Mapping[str, Place] = PLAN, schemas: tuple[str, ...] = SCHEMAS
) -> list[Finding]:
    """Every construct of the tables in ``schemas`` that Citus refuses under ``plan``."""
    found: list[Finding] = []
    tables = _tables(conn, schemas)
    for table in tables:
        if table not in plan:
            found.append(Finding("unplaced", table, "not in the Citus plan (roar/db/citus.py PLAN, docs/scaling.md)"))
    placed = {t: plan[t] for t in tables if t in plan}
    for table, place in placed.items():
        if place.kind == "distributed":
            found += _distributed(conn, table, place)
        if place.kind in ("distributed", "reference"):
            found += _triggers(conn, table, place)
    found += _foreign_keys(conn, placed)
    found += _views(conn, placed, schemas)
    return found


def _distributed(conn: psycopg.Connection, table: str, place: Place) -> list[Finding]:
    assert place.column is not None
    out = []
    column = conn.execute(
        "SELECT attnum, attnotnull FROM pg_attribute WHERE attrelid = %s::regclass AND attname = %s "
        "AND NOT attisdropped",
        (table, place.column),
    ).fetchone()
    if column is None:
        return [Finding("not-null", table, f"has no column {place.column} to distribute by")]
    attnum, not_null = column
    if not not_null:
        out.append(Finding("not-null", table, f"distribution column {place.column} allows NULL"))
    identity = conn.execute(
        "SELECT c.relreplident IN ('d', 'n') AND NOT EXISTS (SELECT 1 FROM pg_constraint k WHERE k.conrelid = c.oid "
        "AND k.contype = 'p') FROM pg_class c WHERE c.oid = %s::regclass",
        (table,),
    ).fetchone()
    if identity and identity[0]:
        out.append(Finding("replica-identity", table, "no primary key or replica identity: Citus will not move its "
                           "shards by logical replication (a rebalance onto a new worker stops at it)"))  # fmt: skip
    for name, kind, covers in conn.execute(
        "SELECT coalesce(con.conname, ic.relname), coalesce(con.contype::text, 'unique index'), "
        "%s = ANY(i.indkey::int2[]) FROM pg_index i JOIN pg_class ic ON ic.oid = i.indexrelid "
        "LEFT JOIN pg_constraint con ON con.conindid = i.indexrelid AND con.conrelid = i.indrelid "
        "WHERE i.indrelid = %s::regclass AND (i.indisunique OR i.indisexclusion) ORDER BY 1",
        (attnum, table),
    ).fetchall():
        if not covers:
            what = {"p": "PRIMARY KEY", "u": "UNIQUE", "x": "EXCLUDE"}.get(kind, kind)
            out.append(Finding("unique", f"{table} {name}", f"{what} without the distribution column {place.column}"))
    return out


def _triggers(conn: psycopg.Connection, table: str, place: Place) -> list[Finding]:
    rows = conn.execute(
        "SELECT t.tgname, format('%%s.%%s', p.pronamespace::regnamespace, p.proname), "
        "t.tgoldtable IS NOT NULL OR t.tgnewtable IS NOT NULL, p.prosrc ~* 'pg_notify|\\mnotify\\M' "
        "FROM pg_trigger t JOIN pg_proc p ON p.oid = t.tgfoid WHERE t.tgrelid = %s::regclass AND NOT t.tgisinternal "
        "ORDER BY 1",
        (table,),
    ).fetchall()
    out = []
    for name, function, transition, notifies in rows:
        notes = [f"runs {function}()"]
        if transition:
            notes.append("statement-level with a transition table: it fires once per shard touched, on its worker")
        if notifies:
            notes.append("NOTIFY on a shard reaches only that worker's listeners, and PostgreSQL refuses to "
                         "PREPARE the two-phase commit of a write to several workers after it")
        detail = f"triggers on {place.kind} tables need citus.enable_unsafe_triggers ({'; '.join(notes)})"
        out.append(Finding("trigger", f"{table} {name}", detail))
    return out


ACTIONS = {"a": "NO ACTION", "r": "RESTRICT", "c": "CASCADE", "n": "SET NULL", "d": "SET DEFAULT"}


def _foreign_keys(conn: psycopg.Connection, placed: Mapping[str, Place]) -> list[Finding]:
    rows = conn.execute(
        "SELECT c.conname, c.conrelid::regclass::text, c.confrelid::regclass::text, c.confupdtype, c.confdeltype, "
        "ARRAY(SELECT a.attname::text FROM unnest(c.conkey) WITH ORDINALITY k(n, i) JOIN pg_attribute a "
        "ON a.attrelid = c.conrelid AND a.attnum = k.n ORDER BY k.i), "
        "ARRAY(SELECT a.attname::text FROM unnest(c.confkey) WITH ORDINALITY k(n, i) JOIN pg_attribute a "
        "ON a.attrelid = c.confrelid AND a.attnum = k.n ORDER BY k.i) "
        "FROM pg_constraint c WHERE c.contype = 'f' ORDER BY 2, 1"
    ).fetchall()
    out = []
    for name, source, target, on_update, on_delete, columns, referenced in rows:
        if source not in placed:
            continue
        here, there = placed[source], placed.get(target, LOCAL)
        where = f"{source} {name} → {target}"

        def refuse(detail: str, where: str = where) -> None:
            out.append(Finding("foreign-key", where, detail))

        if here.kind == "distributed":
            if there.kind == "local":
                refuse("a distributed table cannot reference a coordinator-local table")
                continue
            if there.kind == "distributed" and not (
                here.column in columns
                and there.column in referenced
                and columns.index(here.column) == referenced.index(there.column)
            ):
                refuse("between distributed tables a key must join the distribution columns at the same position")
            if here.column in columns:
                if on_update in "cnd":
                    refuse(f"ON UPDATE {ACTIONS[on_update]} on a key that includes the distribution column "
                           f"{here.column}")  # fmt: skip
                if on_delete in "nd":
                    refuse(f"ON DELETE {ACTIONS[on_delete]} on a key that includes the distribution column "
                           f"{here.column}")  # fmt: skip
        elif there.kind == "distributed":
            refuse(f"a {here.kind} table cannot reference a distributed table")
        elif here.kind == "reference" and there.kind == "local" and (on_update in "cnd" or on_delete in "cnd"):
            refuse("a reference table may reference a coordinator-local table only with NO ACTION or RESTRICT")
    return out


def _views(conn: psycopg.Connection, placed: Mapping[str, Place], schemas: tuple[str, ...]) -> list[Finding]:
    """Views with INSTEAD OF triggers, and the tables they read through any depth of other views."""
    rows = conn.execute(
        """
        WITH RECURSIVE reads(view, rel) AS (
            SELECT v.oid, d.refobjid FROM pg_class v
              JOIN pg_rewrite rw ON rw.ev_class = v.oid
              JOIN pg_depend d ON d.classid = 'pg_rewrite'::regclass AND d.objid = rw.oid
                              AND d.refclassid = 'pg_class'::regclass AND d.refobjid <> v.oid
             WHERE v.relkind = 'v' AND v.relnamespace::regnamespace::text = ANY(%s)
               AND EXISTS (SELECT 1 FROM pg_trigger t WHERE t.tgrelid = v.oid AND NOT t.tgisinternal)
            UNION
            SELECT r.view, d.refobjid FROM reads r
              JOIN pg_rewrite rw ON rw.ev_class = r.rel
              JOIN pg_depend d ON d.classid = 'pg_rewrite'::regclass AND d.objid = rw.oid
                              AND d.refclassid = 'pg_class'::regclass AND d.refobjid <> r.rel
        )
        SELECT DISTINCT format('%%s.%%s', v.relnamespace::regnamespace, v.relname),
                        format('%%s.%%s', t.relnamespace::regnamespace, t.relname)
          FROM reads r JOIN pg_class v ON v.oid = r.view
          JOIN pg_class t ON t.oid = r.rel AND t.relkind IN ('r', 'p') ORDER BY 1, 2
        """,
        (list(schemas),),
    ).fetchall()
    out = []
    for view, table in rows:
        if placed.get(table, LOCAL).kind != "local":
            detail = ("has INSTEAD OF triggers: Citus runs INSERTs through it, but no UPDATE or DELETE (its query "
                      "over Citus tables cannot be modified)")  # fmt: skip
            out.append(Finding("view", f"{view} (reads {table})", detail))
    return out


def main() -> None:
    from roar.db.connect import owner_url
    from roar.settings import Settings

    with psycopg.connect(owner_url(Settings())) as conn:
        found = findings(conn)
    for finding in found:
        print(finding)
    print(f"{len(found)} construct(s) Citus refuses under the plan of docs/scaling.md")


if __name__ == "__main__":
    main()
