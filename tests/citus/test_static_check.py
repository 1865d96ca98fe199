"""roar/db/citus.py's findings, shown to a real Citus: each one refused by the engine, the rest accepted.

The made-up tables of tests/db/test_citus.py (one construct per rule, plus
ones that must pass), and a view with INSTEAD OF triggers over one of them,
go into a database of the cluster. The check reports its findings there (it
reads only PostgreSQL's catalogue); then every flagged construct is taken
away and the tables are placed as the plan says, by ROAR's own
``distribution.distribute`` -- Citus accepts them all;
then each flagged construct alone is put back on the placed tables (a row
with a NULL distribution column is inserted, an UPDATE runs through the
view) -- Citus refuses every one.
"""

from __future__ import annotations

import psycopg
import pytest
from psycopg import sql

from roar.db import citus, cluster, distribution
from tests.citus.conftest import LocalCluster, new_database
from tests.db.test_citus import MADE_UP, PLAN

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

SCHEMA = MADE_UP.replace("CREATE TABLE c.pinned", "CREATE TABLE c.loc2 (name text PRIMARY KEY);\nCREATE TABLE c.pinned")
# a shard of the table moved to the other worker, as a rebalance would (in its own statement: not in a transaction)
MOVE = """
SELECT citus_move_shard_placement(s.shardid, f.nodename, f.nodeport, t.nodename, t.nodeport, 'auto')
  FROM pg_dist_shard s JOIN pg_dist_placement p ON p.shardid = s.shardid
  JOIN pg_dist_node f ON f.groupid = p.groupid
  JOIN pg_dist_node t ON t.groupid <> p.groupid AND t.groupid <> 0
 WHERE s.logicalrelid = '{table}'::regclass LIMIT 1
"""
VIEW = """
CREATE VIEW c.shown AS SELECT object, id FROM c.good;
CREATE FUNCTION c.shown_update() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN RETURN NEW; END $$;
CREATE TRIGGER shown_update INSTEAD OF UPDATE ON c.shown FOR EACH ROW EXECUTE FUNCTION c.shown_update();
"""


def _undo_and_redo(conn: psycopg.Connection, finding: citus.Finding) -> tuple[str, str]:
    """(the statement that removes the flagged construct, the one that brings it back -- or exercises it)."""
    table, _, name = finding.where.partition(" ")
    name = name.split(" → ")[0]
    if finding.rule in ("unique", "foreign-key"):
        row = conn.execute(
            "SELECT pg_get_constraintdef(oid) FROM pg_constraint WHERE conrelid = %s::regclass AND conname = %s",
            (table, name),
        ).fetchone()
        if row is not None:
            return (
                f"ALTER TABLE {table} DROP CONSTRAINT {name}",
                f"ALTER TABLE {table} ADD CONSTRAINT {name} {row[0]}",
            )
        index = conn.execute("SELECT pg_get_indexdef(%s::regclass)", (f"c.{name}",)).fetchone()
        assert index is not None
        return f"DROP INDEX c.{name}", index[0]
    if finding.rule == "trigger":
        definition = conn.execute(
            "SELECT pg_get_triggerdef(oid) FROM pg_trigger WHERE tgrelid = %s::regclass AND tgname = %s", (table, name)
        ).fetchone()
        assert definition is not None
        return f"DROP TRIGGER {name} ON {table}", definition[0]
    if finding.rule == "not-null":
        column = PLAN[table].column
        undo = f"ALTER TABLE {table} ALTER COLUMN {column} SET NOT NULL"
        return (
            undo,
            f"ALTER TABLE {table} ALTER COLUMN {column} DROP NOT NULL; INSERT INTO {table} ({column}) VALUES (NULL)",
        )
    if finding.rule == "view":
        return "SELECT 1", "UPDATE c.shown SET id = id"
    if finding.rule == "replica-identity":
        return f"ALTER TABLE {table} REPLICA IDENTITY FULL", (
            f"ALTER TABLE {table} REPLICA IDENTITY DEFAULT\n" + MOVE.format(table=table)
        )
    raise AssertionError(f"no way to show {finding} to Citus")


def test_every_finding_is_refused_by_citus_and_nothing_else_is(citus_cluster: LocalCluster):
    settings = new_database(citus_cluster, migrated=False)
    try:
        assert settings.database_url is not None
        with psycopg.connect(settings.database_url, autocommit=True) as conn:
            conn.execute(SCHEMA + VIEW)
            found = [f for f in citus.findings(conn, PLAN, schemas=("c",)) if f.rule != "unplaced"]
            assert {f.rule for f in found} == {
                "unique",
                "not-null",
                "foreign-key",
                "trigger",
                "view",
                "replica-identity",
            }
            steps = {f: _undo_and_redo(conn, f) for f in found}
            for undo, _ in steps.values():
                conn.execute(undo)
            with conn.transaction():  # accepted: without the flagged constructs nothing is refused
                distribution.distribute(conn, PLAN, schemas=("c",))
            assert conn.execute("SHOW citus.enable_unsafe_triggers").fetchone() == ("off",)
            assert distribution.pending(conn, PLAN, schemas=("c",)) == []
            accepted = []
            for finding, (_, redo) in steps.items():
                try:
                    for statement in redo.split("\n", 1) if finding.rule == "replica-identity" else [redo]:
                        conn.execute(sql.SQL(statement))  # type: ignore[arg-type]
                except psycopg.Error as refused:
                    if finding.rule == "replica-identity":
                        assert "REPLICA IDENTITY" in str(refused), refused  # refused for this reason, not another
                    continue
                accepted.append(finding)
            assert accepted == [], f"Citus accepted what the check reports: {accepted}"
    finally:
        cluster.drop_database(citus_cluster.refresh().made, settings.database_name)
