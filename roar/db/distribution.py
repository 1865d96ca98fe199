"""ROAR's schema on a Citus coordinator: the nodes prepared before the migrations, the tables placed after them.

``roar migrate`` against a coordinator (``ROAR_DATABASE_URL``) runs
:func:`prepare`, the Alembic migrations, then :func:`distribute`; ``roar db
distribute`` runs the last step alone. Everything here is idempotent: a step
already done is skipped, so a re-run, or a run after a new migration, only
does what is new (a new table is placed by declaring it in
:data:`roar.db.citus.PLAN`). Citus's own catalogue (``pg_dist_partition``,
``pg_dist_object``) is the record of what was done; :func:`state` reads it.

What a running Citus showed, and why each step is here:

* **Roles.** Citus opens its connections to the workers *as the current
  user*, so every role that runs a distributed statement (by ``SET ROLE`` in a
  migration, or as the owner of a ``SECURITY DEFINER`` function) must exist
  on every node and be allowed to log in there; and a connection opened for
  one role cannot see what another role's connection created in the same
  transaction. Migration 0001 creates the roles and then, as ``roar_owner``,
  the schema: the worker connection as ``roar_owner`` failed, because the
  role it needed was not committed yet. :func:`prepare` creates ROAR's roles
  (``LOGIN``, without a password) and the database grants before any
  migration, each in its own committed statement, which Citus propagates.
* **Objects created in a migration's transaction** are not propagated while
  it runs (``citus.create_object_propagation = deferred``, set by
  ``roar.db.migrate``): a migration switches roles between statements, and
  a function created through one role's connection to a worker is invisible
  to the next role's. They reach the workers afterwards, here, with Citus's
  own ``create_distributed_function`` (which also sets owner and grants).
* **Functions before tables.** Copying a registry's rows into its shards
  fires its triggers on the workers, so the functions the triggers call must
  be there first; functions whose definition depends on a table still local
  can only follow once the table is placed: two rounds.
* **Foreign keys.** Creating a reference table turns every local table
  chained to it by a foreign key into a Citus local table (so does creating
  a table with such a key, in a later migration), and a Citus local table
  with an identity column cannot then become distributed. The foreign
  keys of the tables to distribute are taken off first and put back after,
  with ``ON UPDATE CASCADE`` on the distribution column made ``NO ACTION``
  (Citus refuses the cascade: it would move rows between shards), so under
  Citus an object is not renamed by an ``UPDATE`` of ``roar.object`` (the
  foreign key refuses it while rows name it).
* **Function privileges.** Citus repeats a function's ``GRANT``\\s on the
  workers but not a ``REVOKE ... FROM PUBLIC``: the workers' copies of
  ``roar.merge_*`` (``SECURITY DEFINER``) were executable by anyone who
  could connect to a worker. :func:`distribute` revokes there what the
  coordinator revoked, and :func:`function_acl_mismatches` checks it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import psycopg
from psycopg import sql

from roar.db.citus import PLAN, Place

ROLES = ("roar_owner", "roar_client", "roar_learner", "roar_bulk_writer", "roar_filler")
"""Every role ROAR's migrations create (tests/db/test_distribution.py checks the list against them)."""

SCHEMAS = ("roar",)

Report = Callable[[str], None]


def _quiet(_: str) -> None:
    return None


def is_citus(conn: psycopg.Connection) -> bool:
    """True when the database has the Citus extension (its coordinator, for ROAR: ROAR_DATABASE_URL names it)."""
    return conn.execute("SELECT 1 FROM pg_extension WHERE extname = 'citus'").fetchone() is not None


def prepare(conn: psycopg.Connection) -> None:
    """Create ROAR's roles and the database grants on every node, committed, before the migrations run.

    ``conn`` must be in autocommit mode: each statement is its own transaction, which Citus propagates to every
    node (a role created inside the migration's transaction would not be usable by the workers' connections).
    """
    assert conn.autocommit, "prepare needs an autocommit connection"
    found = conn.execute("SELECT rolname FROM pg_roles WHERE rolname = ANY(%s)", (list(ROLES),)).fetchall()
    existing = {name for (name,) in found}
    for role in ROLES:
        verb = "ALTER" if role in existing else "CREATE"
        conn.execute(sql.SQL(verb + " ROLE {} LOGIN").format(sql.Identifier(role)))
    database = conn.execute("SELECT current_database()").fetchone()
    assert database is not None
    conn.execute(sql.SQL("GRANT CONNECT, CREATE, TEMPORARY ON DATABASE {} TO roar_owner").format(
        sql.Identifier(database[0])))  # fmt: skip
    conn.execute(sql.SQL("GRANT CONNECT, TEMPORARY ON DATABASE {} TO roar_client, roar_learner").format(
        sql.Identifier(database[0])))  # fmt: skip
    conn.execute(sql.SQL("GRANT TEMPORARY ON DATABASE {} TO roar_bulk_writer, roar_filler").format(
        sql.Identifier(database[0])))  # fmt: skip


@dataclass(frozen=True)
class Placed:
    table: str
    kind: str  # distributed, reference, local, or none (not a Citus table yet)
    column: str | None
    colocation: int | None


def state(conn: psycopg.Connection, schemas: tuple[str, ...] = SCHEMAS) -> dict[str, Placed]:
    """Where each of ROAR's tables is now, from Citus's catalogue."""
    rows = conn.execute(
        """
        SELECT format('%%s.%%s', n.nspname, c.relname),
               CASE p.partmethod WHEN 'h' THEN 'distributed' WHEN 'n' THEN
                    CASE p.repmodel WHEN 't' THEN 'reference' ELSE 'local' END ELSE 'none' END,
               CASE WHEN p.partmethod = 'h' THEN column_to_column_name(p.logicalrelid, p.partkey) END,
               CASE WHEN p.partmethod = 'h' THEN p.colocationid END
          FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
          LEFT JOIN pg_dist_partition p ON p.logicalrelid = c.oid
         WHERE c.relkind IN ('r', 'p') AND NOT c.relispartition AND n.nspname = ANY(%s)
        """,
        (list(schemas),),
    ).fetchall()
    return {table: Placed(table, kind, column, colocation) for table, kind, column, colocation in rows}


def pending(
    conn: psycopg.Connection, plan: Mapping[str, Place] = PLAN, schemas: tuple[str, ...] = SCHEMAS
) -> list[str]:
    """The tables not (yet) where the plan puts them; empty when the schema is distributed as planned."""
    now = state(conn, schemas)
    return sorted(t for t, placed in now.items() if t in plan and (placed.kind, placed.column) != (
        plan[t].kind, plan[t].column))  # fmt: skip


class DistributionError(RuntimeError):
    """The schema cannot be placed as planned; the message says what to do."""


def distribute(
    conn: psycopg.Connection,
    plan: Mapping[str, Place] = PLAN,
    report: Report = _quiet,
    schemas: tuple[str, ...] = SCHEMAS,
) -> list[str]:
    """Place every table of ``schemas`` (ROAR's) as ``plan`` says, in one transaction; return what was done.

    Idempotent: tables already placed are left alone. The caller commits (``conn`` not in autocommit).
    """
    now = state(conn, schemas)
    # a table the plan names that this schema has not got yet (a database at an older revision): placed by the
    # `roar migrate` that creates it
    plan = {table: place for table, place in plan.items() if table in now}
    unplaced = sorted(t for t in now if t not in plan)
    if unplaced:
        raise DistributionError(f"these tables have no place in roar/db/citus.py PLAN (docs/scaling.md): {unplaced}")
    moved = sorted(t for t, p in now.items() if p.kind not in ("none", plan[t].kind)
                   and not (p.kind == "local" and plan[t].kind != "local"))  # fmt: skip
    if moved:
        raise DistributionError(f"{moved} are placed otherwise than PLAN says: move them by hand (undistribute_table)")
    conn.execute("SET LOCAL citus.enable_unsafe_triggers = on")
    conn.execute("SET LOCAL citus.multi_shard_modify_mode = 'sequential'")
    done: list[str] = []
    relations = _relations(conn, schemas)
    _distribute_functions(conn, done, schemas)  # the first round: what the registries' triggers call
    to_distribute = [t for t, place in plan.items() if place.kind == "distributed"
                     and now.get(t, _NONE).kind in ("none", "local")]  # fmt: skip
    keys = _take_off_foreign_keys(conn, to_distribute)
    # a table created with a foreign key to a reference table (by a migration after the schema was distributed)
    # was made a Citus local table at once; without its keys Citus made most of them plain again, the rest here
    after = state(conn, schemas)
    for table in to_distribute:
        if after[table].kind == "local":
            conn.execute("SELECT undistribute_table(%s)", (table,))
    for table, place in plan.items():
        if place.kind == "reference" and now.get(table, _NONE).kind != "reference":
            report(f"reference table {table}")
            conn.execute("SELECT create_reference_table(%s)", (table,))
            done.append(f"reference {table}")
    anchors: dict[str, str] = {}  # distribution column type -> the first table distributed by it
    for table, place in plan.items():
        if place.kind != "distributed":
            continue
        kind = _column_type(conn, table, place)
        if table in to_distribute:
            report(f"distributing {table} by {place.column}")
            conn.execute("SELECT create_distributed_table(%s, %s, colocate_with => %s)",
                         (table, place.column, anchors.get(kind, "default")))  # fmt: skip
            done.append(f"distributed {table} by {place.column}")
        anchors.setdefault(kind, table)
    for table in plan:
        if plan[table].kind == "local" and state(conn, schemas)[table].kind == "none":
            # with the local tables its foreign keys chain it to (roar.tower_context to roar.execution_step):
            # Citus refuses to add one table of such a pair alone
            conn.execute("SELECT citus_add_local_table_to_metadata(%s, cascade_via_foreign_keys => true)", (table,))
            done.append(f"coordinator-local {table}")
    _put_back_foreign_keys(conn, keys, plan)
    _restore(conn, relations, done, schemas)
    late = _distribute_functions(conn, done, schemas)
    if late:
        raise DistributionError(f"these functions could not be created on the workers: {late}")
    _revoke_on_workers(conn, schemas)
    _sequential_sessions(conn, done)
    return done


SESSION_ROLES = ("roar_client", "roar_learner")


def _sequential_sessions(conn: psycopg.Connection, done: list[str]) -> None:
    """Make ROAR's login roles run multi-shard statements over one connection per worker.

    Citus refuses to modify a reference table in a transaction that already ran a multi-shard statement over
    several connections to one worker ("cannot modify table ... because there was a parallel operation on a
    distributed table"): a refit writes its predictions across the shards, then the run's record in the
    reference table ``roar.model_run``; an import reads the knowledge, then registers objects. In sequential mode
    the statement still runs on every worker at once, each worker's shards one after another.
    """
    database = conn.execute("SELECT current_database()").fetchone()
    assert database is not None
    for role in SESSION_ROLES:
        if conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s", (role,)).fetchone() is None:
            continue  # no ROAR schema here (a database distributed by a test)
        current = conn.execute(
            "SELECT 1 FROM pg_db_role_setting s JOIN pg_database d ON d.oid = s.setdatabase "
            "WHERE d.datname = %s AND s.setrole = %s::regrole "
            "AND 'citus.multi_shard_modify_mode=sequential' = ANY (s.setconfig)",
            (database[0], role),
        ).fetchone()
        if current is None:
            conn.execute(sql.SQL("ALTER ROLE {} IN DATABASE {} SET citus.multi_shard_modify_mode = 'sequential'")
                         .format(sql.Identifier(role), sql.Identifier(database[0])))  # fmt: skip
            done.append(f"sequential multi-shard statements for {role}")


_NONE = Placed("", "none", None, None)


def _column_type(conn: psycopg.Connection, table: str, place: Place) -> str:
    row = conn.execute(
        "SELECT format_type(atttypid, atttypmod) FROM pg_attribute WHERE attrelid = %s::regclass AND attname = %s",
        (table, place.column),
    ).fetchone()
    if row is None:
        raise DistributionError(f"{table} has no column {place.column} to be distributed by")
    return str(row[0])


def _distribute_functions(conn: psycopg.Connection, done: list[str], schemas: tuple[str, ...]) -> list[str]:
    """Create on the workers every function of ROAR's schemas not there yet; those that cannot be yet, returned."""
    missing = [name for (name,) in conn.execute(
        "SELECT p.oid::regprocedure::text FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace "
        "WHERE n.nspname = ANY(%s) AND NOT EXISTS (SELECT 1 FROM pg_dist_object d WHERE d.classid = "
        "'pg_proc'::regclass AND d.objid = p.oid) ORDER BY p.oid", (list(schemas),))]  # fmt: skip
    late = []
    for name in missing:
        try:
            with conn.transaction():
                conn.execute("SELECT create_distributed_function(%s::regprocedure)", (name,))
        except psycopg.Error:
            late.append(name)
            continue
        done.append(f"function {name}")
    return late


@dataclass(frozen=True)
class ForeignKey:
    table: str
    name: str
    definition: str  # pg_get_constraintdef


def _take_off_foreign_keys(conn: psycopg.Connection, tables: list[str]) -> list[ForeignKey]:
    """Drop the foreign keys of the tables about to be distributed (see the module docstring); returned to restore."""
    keys = [ForeignKey(*row) for row in conn.execute(
        "SELECT conrelid::regclass::text, conname, pg_get_constraintdef(oid) FROM pg_constraint "
        "WHERE contype = 'f' AND conrelid = ANY(%s::regclass[]) ORDER BY 1, 2", (tables,))]  # fmt: skip
    for key in keys:
        try:
            with conn.transaction():
                conn.execute(sql.SQL("ALTER TABLE {} DROP CONSTRAINT {}").format(
                    sql.SQL(key.table), sql.Identifier(key.name)))  # fmt: skip
        except psycopg.errors.FeatureNotSupported as exc:
            # the table is a Citus local table (it was created with a key to a reference table) that Citus cannot
            # make plain again: it refuses that for a table with an identity column
            raise DistributionError(
                f"{key.table} was made a Citus local table when its migration gave it a foreign key to a reference "
                f"table, and Citus cannot undo that ({exc.diag.message_primary}): give the table a sequence default "
                "instead of an identity column, or distribute it in the migration that creates it (docs/scaling.md)"
            ) from exc
    return keys


def _put_back_foreign_keys(conn: psycopg.Connection, keys: list[ForeignKey], plan: Mapping[str, Place]) -> None:
    for key in keys:
        definition = key.definition
        column = plan[key.table].column
        if column and definition.startswith(f"FOREIGN KEY ({column})"):
            definition = definition.replace(" ON UPDATE CASCADE", "")  # refused on the distribution column
        conn.execute(sql.SQL("ALTER TABLE {} ADD CONSTRAINT {} " + definition).format(
            sql.SQL(key.table), sql.Identifier(key.name)))  # fmt: skip


def _revoke_on_workers(conn: psycopg.Connection, schemas: tuple[str, ...]) -> None:
    """Revoke PUBLIC's EXECUTE on the workers' copies of functions where the coordinator revoked it."""
    for (name,) in conn.execute(
        "SELECT p.oid::regprocedure::text FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace "
        "WHERE n.nspname = ANY(%s) AND p.proacl IS NOT NULL AND NOT EXISTS "
        "(SELECT 1 FROM aclexplode(p.proacl) a WHERE a.grantee = 0 AND a.privilege_type = 'EXECUTE')",
        (list(schemas),),
    ).fetchall():
        # a no-op on the coordinator; Citus sends it to the workers' copies, in this transaction
        conn.execute(sql.SQL("REVOKE EXECUTE ON FUNCTION {} FROM PUBLIC").format(sql.SQL(name)))


@dataclass(frozen=True)
class Relation:
    """What Citus loses converting a table: the views over it are recreated bare (no privileges, comments or
    INSTEAD OF triggers), and a converted table forgets its comments."""

    name: str
    kind: str  # TABLE or VIEW
    grants: tuple[tuple[str, str, bool], ...]  # (grantee, privilege, grantable)
    comment: str | None
    column_comments: tuple[tuple[str, str], ...]
    triggers: tuple[tuple[str, str], ...]  # (name, pg_get_triggerdef)


def _relations(conn: psycopg.Connection, schemas: tuple[str, ...]) -> list[Relation]:
    """ROAR's tables and views as they are, before Citus converts the tables (and recreates the views over them)."""
    found = []
    for oid, name, kind, comment in conn.execute(
        "SELECT c.oid, format('%%I.%%I', n.nspname, c.relname), c.relkind, obj_description(c.oid, 'pg_class') "
        "FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
        "WHERE c.relkind IN ('r', 'v') AND NOT c.relispartition AND n.nspname = ANY(%s) "
        "AND NOT EXISTS (SELECT 1 FROM pg_depend d WHERE d.objid = c.oid AND d.deptype = 'e') ORDER BY 2",
        ([*schemas, "public"],),
    ).fetchall():
        grants = conn.execute(
            "SELECT CASE WHEN a.grantee = 0 THEN 'PUBLIC' ELSE quote_ident(a.grantee::regrole::text) END, "
            "a.privilege_type, a.is_grantable FROM pg_class c, aclexplode(c.relacl) a "
            "WHERE c.oid = %s AND a.grantee <> c.relowner ORDER BY 1, 2",
            (oid,),
        ).fetchall()
        columns = conn.execute(
            "SELECT quote_ident(attname), col_description(attrelid, attnum) FROM pg_attribute "
            "WHERE attrelid = %s AND attnum > 0 AND col_description(attrelid, attnum) IS NOT NULL",
            (oid,),
        ).fetchall()
        triggers = conn.execute(
            "SELECT tgname, pg_get_triggerdef(oid) FROM pg_trigger WHERE tgrelid = %s AND NOT tgisinternal", (oid,)
        ).fetchall()
        found.append(Relation(name, "VIEW" if kind == "v" else "TABLE", tuple(grants), comment, tuple(columns),
                              tuple(triggers)))  # fmt: skip
    return found


def _restore(conn: psycopg.Connection, views: list[Relation], done: list[str], schemas: tuple[str, ...]) -> None:
    """Give every recreated view and converted table back its privileges, comments and triggers."""
    now = {v.name: v for v in _relations(conn, schemas)}
    for view in views:
        current = now.get(view.name)
        if current is None or current == view:
            continue
        name = sql.SQL(view.name)
        for grantee, privilege, grantable in set(view.grants) - set(current.grants):
            option = " WITH GRANT OPTION" if grantable else ""
            conn.execute(sql.SQL(f"GRANT {privilege} ON {{}} TO {grantee}{option}").format(name))
        if view.comment != current.comment:
            conn.execute(sql.SQL(f"COMMENT ON {view.kind} {{}} IS {{}}").format(name, sql.Literal(view.comment)))
        for column, comment in set(view.column_comments) - set(current.column_comments):
            conn.execute(sql.SQL("COMMENT ON COLUMN {}.{} IS {}").format(name, sql.SQL(column), sql.Literal(comment)))
        missing = {n for n, _ in view.triggers} - {n for n, _ in current.triggers}
        for trigger, definition in view.triggers:
            if trigger in missing:
                conn.execute(definition)
        done.append(f"restored what Citus dropped of {view.name}")


@dataclass(frozen=True)
class Rebalance:
    job: int | None  # the background job, None when the shards were balanced already
    moves: int  # shard moves it made
    state: str


def rebalance(conn: psycopg.Connection, wait: bool = True) -> Rebalance:
    """Spread the shards over every worker (``citus_rebalance_start``); wait for it unless ``wait`` is False.

    The moves copy each shard group by logical replication and switch over with a short write lock, so reads and
    writes go on meanwhile. ``conn`` must be in autocommit mode (the job runs in the background).
    """
    assert conn.autocommit, "rebalance needs an autocommit connection"
    row = conn.execute("SELECT citus_rebalance_start()").fetchone()
    job = None if row is None or row[0] is None else int(row[0])
    if job is None:
        return Rebalance(None, 0, "balanced")
    if not wait:
        return Rebalance(job, 0, "running")
    conn.execute("SELECT citus_rebalance_wait()")
    state, moves = conn.execute(
        "SELECT j.state::text, (SELECT count(*) FROM pg_dist_background_task t WHERE t.job_id = j.job_id "
        "AND t.command LIKE '%%citus_move_shard_placement%%') FROM pg_dist_background_job j WHERE j.job_id = %s",
        (job,),
    ).fetchone() or ("unknown", 0)
    return Rebalance(job, int(moves), str(state))


def workers(conn: psycopg.Connection) -> list[tuple[str, int]]:
    """The active worker nodes the coordinator knows (host, port)."""
    return [(str(h), int(p)) for h, p in conn.execute("SELECT * FROM citus_get_active_worker_nodes() ORDER BY 2")]
