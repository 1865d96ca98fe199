"""`roar migrate` against a Citus coordinator: roles on every node, the tables placed as planned, nothing lost.

The single-node database (the session's embedded server, migrated the same
way) is the reference: after distribution the coordinator must offer the same
functions, privileges, views and triggers, and every worker the same roles
and function privileges as the coordinator.
"""

from __future__ import annotations

import psycopg
import pytest
from alembic.script import ScriptDirectory

from roar.db import citus, cluster, distribution, migrate
from tests.citus.conftest import LocalCluster, new_database

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

FUNCTIONS = (
    "SELECT p.oid::regprocedure::text, p.proowner::regrole::text, "
    "ARRAY(SELECT a::text FROM unnest(p.proacl) a ORDER BY 1), p.prosecdef "
    "FROM pg_proc p WHERE p.pronamespace = 'roar'::regnamespace ORDER BY 1"
)
RELATIONS = (
    "SELECT format('%s.%s', n.nspname, c.relname), c.relkind::text, c.relowner::regrole::text, "
    "ARRAY(SELECT a::text FROM unnest(c.relacl) a ORDER BY 1), obj_description(c.oid, 'pg_class') IS NOT NULL, "
    "(SELECT count(*) FROM pg_trigger t WHERE t.tgrelid = c.oid AND NOT t.tgisinternal) "
    "FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
    "WHERE n.nspname IN ('roar', 'public') AND c.relkind IN ('r', 'v') "
    "AND NOT EXISTS (SELECT 1 FROM pg_depend d WHERE d.objid = c.oid AND d.deptype = 'e') ORDER BY 1"
)
ROLES = "SELECT rolname, rolcanlogin FROM pg_roles WHERE rolname LIKE 'roar\\_%' ORDER BY 1"


def _rows(url: str, query: str) -> list[tuple]:
    with psycopg.connect(url) as conn:
        return conn.execute(query).fetchall()


def test_migrate_places_every_table_as_the_plan_says(citus_db):
    with psycopg.connect(citus_db.database_url) as conn:
        assert distribution.pending(conn) == []
        placed = distribution.state(conn)
        assert migrate.current_revision(citus_db.database_url) == migrate.head_revision()
    assert {t: (p.kind, p.column) for t, p in placed.items()} == {t: (p.kind, p.column) for t, p in citus.PLAN.items()}
    groups = {p.colocation for p in placed.values() if p.kind == "distributed"}
    assert len(groups) == 1, f"the distributed tables are not co-located: {groups}"


def test_the_coordinator_offers_what_one_node_offers(citus_db, db):
    """Functions, privileges, views (with their INSTEAD OF triggers and comments) and triggers, as on one node."""
    for query in (FUNCTIONS, RELATIONS):
        single = _rows(db.database_url, query)
        distributed = _rows(citus_db.database_url, query)
        assert distributed == single


def test_every_worker_has_the_roles_and_function_privileges_of_the_coordinator(citus_db, citus_cluster):
    made = citus_cluster.refresh().made
    name = citus_db.database_name
    expected_roles = [(role, True) for role in sorted(distribution.ROLES)]
    coordinator = _rows(made.url(name), FUNCTIONS)
    for node in made.workers:
        assert _rows(made.url(name, node.index), ROLES) == expected_roles, node.name
        assert _rows(made.url(name, node.index), FUNCTIONS) == coordinator, node.name


def test_the_roles_list_covers_every_role_the_migrations_create(db):
    """distribution.prepare must make each of them on every node first; a new role in a migration goes there."""
    created = [r for r, _ in _rows(db.database_url, ROLES)]
    assert created == sorted(distribution.ROLES)


def test_distributing_again_does_nothing(citus_db):
    with psycopg.connect(citus_db.database_url) as conn:
        assert distribution.distribute(conn) == []


def test_a_schema_migrated_to_the_first_citus_revision_and_distributed_takes_every_later_migration(
    citus_cluster: LocalCluster, citus_db
):
    """How a user's cluster meets a new migration: distributed first, then `roar migrate` again.

    Every migration after CITUS_READY runs here against distributed tables (the fresh path creates them all
    before distributing); the result must be what the fresh path gives.
    """
    script = ScriptDirectory.from_config(migrate._config())
    later = [r.revision for r in script.walk_revisions(base=CITUS_READY, head="heads")]
    assert later[-1] == CITUS_READY
    settings = new_database(citus_cluster, migrated=False)
    try:
        assert settings.database_url is not None
        migrate.upgrade(settings.database_url, CITUS_READY)
        migrate.upgrade(settings.database_url)
        assert migrate.current_revision(settings.database_url) == migrate.head_revision()
        for query in (FUNCTIONS, RELATIONS):
            assert _rows(settings.database_url, query) == _rows(citus_db.database_url, query)
    finally:
        cluster.drop_database(citus_cluster.refresh().made, settings.database_name)


CITUS_READY = "0016"  # the first revision whose schema Citus takes (migration 0016)


PROBE_PLAN = {**citus.PLAN, "roar.probe": citus.DISTRIBUTED_BY_OBJECT}


@pytest.mark.parametrize("key", ["bigserial", "bigint GENERATED ALWAYS AS IDENTITY"])
def test_a_table_a_later_migration_creates_with_a_key_to_a_reference_table(citus_db, key):
    """Citus makes such a table a Citus local table at once; distribute places it, or says why it cannot."""
    with psycopg.connect(citus_db.database_url) as conn:
        conn.execute(f"CREATE TABLE roar.probe (id {key}, object text NOT NULL REFERENCES roar.object (name), "
                     "PRIMARY KEY (object, id))")  # fmt: skip
        conn.commit()
        assert distribution.state(conn)["roar.probe"].kind == "local"
        if "IDENTITY" in key:
            with pytest.raises(distribution.DistributionError, match=r"roar\.probe was made a Citus local table"):
                distribution.distribute(conn, PROBE_PLAN)
            conn.rollback()
            assert distribution.state(conn)["roar.probe"].kind == "local"
            return
        distribution.distribute(conn, PROBE_PLAN)
        conn.commit()
        placed = distribution.state(conn)["roar.probe"]
        assert (placed.kind, placed.column) == ("distributed", "object")
        keys = conn.execute("SELECT pg_get_constraintdef(oid) FROM pg_constraint "
                            "WHERE conrelid = 'roar.probe'::regclass AND contype = 'f'").fetchall()  # fmt: skip
        assert keys == [("FOREIGN KEY (object) REFERENCES roar.object(name)",)]
        assert distribution.pending(conn, PROBE_PLAN) == []
