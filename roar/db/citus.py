"""Which constructs of ROAR's schema Citus would refuse, for a placement of its tables (docs/scaling.md).

Citus cannot be installed on the development machines, so this is a check
of the catalogue against the rules Citus enforces when a table is
distributed, written down from its documentation and its source (Citus 12/13,
``src/backend/distributed/commands/foreign_constraint.c`` and
``commands/trigger.c``):

* a PRIMARY KEY, UNIQUE or EXCLUDE constraint, or a unique index, of a
  distributed table must include the distribution column ("Distributed
  relations cannot have UNIQUE, EXCLUDE, or PRIMARY KEY constraints that do
  not include the partition column");
* the distribution column must be NOT NULL (an INSERT of NULL there fails);
* foreign keys: a distributed table may reference a reference table, or a
  co-located distributed table on the distribution column at the same
  position; a reference table or a coordinator-local table may not
  reference a distributed one, and a distributed table may not reference a
  local one; when the referencing columns include the distribution column,
  ON UPDATE CASCADE / SET NULL / SET DEFAULT and ON DELETE SET NULL / SET
  DEFAULT are refused; a reference table may reference a coordinator-local
  (citus local) table only with NO ACTION or RESTRICT;
* triggers on distributed and on reference tables are refused unless
  ``citus.enable_unsafe_triggers`` is on (triggers on citus local tables are
  always allowed);
* identity and serial columns of distributed tables should be bigint (Citus
  gives every node its own range of a bigint sequence);
* "modifying views when the query contains Citus tables is not supported":
  a view with INSTEAD OF triggers over a distributed or reference table.

What it does not check (documented in docs/scaling.md): volatile functions
inside UPDATEs of distributed tables, multi-shard INSERT ... SELECT ... ON
CONFLICT in the merge functions, and anything only a running Citus shows.

    python -m roar.db.citus     # the findings for the configured database
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import psycopg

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
    # the knowledge tables: every row is about one object, and a refit or a read of one object stays on one shard
    "roar.action_object": DISTRIBUTED_BY_OBJECT,
    "roar.object_feature": DISTRIBUTED_BY_OBJECT,
    "roar.interaction": DISTRIBUTED_BY_OBJECT,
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
    "roar.change": LOCAL,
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
    # the taxonomy (migration 0015): an object's categories beside its knowledge rows; the is-a edges between
    # categories and the categories a role takes are small and read by every refit, so on every node
    "roar.object_category": DISTRIBUTED_BY_OBJECT,
    "roar.category_parent": REFERENCE,
    "roar.role_category": REFERENCE,
}
"""The placement docs/scaling.md proposes. A new table of the schema must be added here (the test says so)."""

SCHEMAS = ("roar", "public")


@dataclass(frozen=True)
class Finding:
    rule: str  # unplaced, unique, not-null, foreign-key, trigger, identity, view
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
    """Every construct of the tables in ``schemas`` that Citus would refuse under ``plan``."""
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
    for name, type_name in conn.execute(
        "SELECT a.attname, format_type(a.atttypid, a.atttypmod) FROM pg_attribute a "
        "LEFT JOIN pg_attrdef d ON d.adrelid = a.attrelid AND d.adnum = a.attnum "
        "WHERE a.attrelid = %s::regclass AND a.attnum > 0 AND NOT a.attisdropped AND a.atttypid <> 'bigint'::regtype "
        "AND (a.attidentity <> '' OR pg_get_expr(d.adbin, d.adrelid) LIKE 'nextval(%%')",
        (table,),
    ).fetchall():
        out.append(Finding("identity", f"{table}.{name}", f"a {type_name} sequence: Citus needs bigint"))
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
            notes.append("statement-level with a transition table: it would fire once per shard touched")
        if notifies:
            notes.append("NOTIFY from a worker reaches only that node's listeners")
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
            out.append(Finding("view", f"{view} (reads {table})", "has INSTEAD OF triggers; Citus documents "
                               "'modifying views when the query contains Citus tables is not supported' (whether "
                               "that covers INSTEAD OF triggers was not verified)"))  # fmt: skip
    return out


def main() -> None:
    from roar.db.connect import owner_url
    from roar.settings import Settings

    with psycopg.connect(owner_url(Settings())) as conn:
        found = findings(conn)
    for finding in found:
        print(finding)
    print(f"{len(found)} construct(s) Citus would refuse under the plan of docs/scaling.md")


if __name__ == "__main__":
    main()
