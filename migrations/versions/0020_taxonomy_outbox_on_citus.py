"""Under Citus a change of the taxonomy writes no outbox entry from the coordinator either, only on one node.

Revision ID: 0020
Revises: 0019
Create Date: 2026-12-20

``roar.categories_changed`` (0015, 0016) is the taxonomy tables' statement trigger: on one node it writes an
outbox entry for each relation table and notifies, so both learn the new categories. 0016 made it write
nothing where it fires on a shard (a node's copy of the reference tables), but on a Citus coordinator it also
fires on the tables themselves, and there it wrote the distributed ``roar.change`` as its owner (it is
``SECURITY DEFINER``): Citus opened connections to the workers as ``roar_owner`` inside the client's
transaction, and the client's next statement on the knowledge or the outbox, over its own connections to the
same shard groups, was refused ("cannot perform query on placements that were modified in this transaction by
a different user"). Adding a category and then asking for a cell in one transaction -- what
``tests/worker/test_taxonomy.py`` does -- failed on the cluster.

The trigger now writes nothing wherever ``roar.change`` is a distributed table (one path per engine, in one
function): the outbox write needs its owner's rights (a client may not write ``roar.change``,
``tests/db/test_roles.py``), and on a cluster those rights cost the client's transaction its next statement. As
docs/scaling.md already said, on a cluster a category change is learned at the relation tables' next refit,
which any knowledge change starts. On one node nothing changes.
"""

from __future__ import annotations

from alembic import op

revision = "0020"
down_revision = "0019"
branch_labels = None
depends_on = None

UPGRADE = r"""
CREATE OR REPLACE FUNCTION roar.categories_changed() RETURNS trigger LANGUAGE plpgsql SECURITY DEFINER
SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    distributed boolean := false;
BEGIN
    -- under Citus this fires on a shard (a node's copy of a reference table), where it may not write the
    -- distributed outbox nor NOTIFY (see roar.record_change), and on the coordinator's tables, where the write,
    -- as this function's owner, would leave the client's transaction unable to touch the outbox's shard groups
    -- again ("modified in this transaction by a different user"): on a cluster the relation tables learn the new
    -- categories at their next refit (docs/scaling.md)
    IF roar.citus_shard_of(TG_RELID) IS NOT NULL THEN
        RETURN NULL;
    END IF;
    IF to_regclass('pg_catalog.pg_dist_partition') IS NOT NULL THEN
        EXECUTE 'SELECT EXISTS (SELECT 1 FROM pg_catalog.pg_dist_partition '
                'WHERE logicalrelid = ''roar.change''::regclass AND partmethod = ''h'')' INTO distributed;
        IF distributed THEN
            RETURN NULL;
        END IF;
    END IF;
    -- the relation learners take the category closure as side features: both tables learn again
    INSERT INTO roar.change (table_name, op, keys)
    SELECT t, 'UPDATE', jsonb_build_object('categories', TG_TABLE_NAME)
    FROM unnest(ARRAY['roar.action_object', 'roar.interaction']) AS t;
    PERFORM pg_notify('roar_change', 'roar.action_object');
    PERFORM pg_notify('roar_change', 'roar.interaction');
    RETURN NULL;
END
$$;
"""

DOWNGRADE = r"""
CREATE OR REPLACE FUNCTION roar.categories_changed() RETURNS trigger LANGUAGE plpgsql SECURITY DEFINER
SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    -- under Citus this fires on a shard (of roar.object_category, or a node's copy of a reference table): there it
    -- may not write the distributed outbox nor NOTIFY (see roar.record_change); the relation tables then learn the
    -- new categories at their next refit (docs/scaling.md)
    IF roar.citus_shard_of(TG_RELID) IS NOT NULL THEN
        RETURN NULL;
    END IF;
    -- the relation learners take the category closure as side features: both tables learn again
    INSERT INTO roar.change (table_name, op, keys)
    SELECT t, 'UPDATE', jsonb_build_object('categories', TG_TABLE_NAME)
    FROM unnest(ARRAY['roar.action_object', 'roar.interaction']) AS t;
    PERFORM pg_notify('roar_change', 'roar.action_object');
    PERFORM pg_notify('roar_change', 'roar.interaction');
    RETURN NULL;
END
$$;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(f"SET LOCAL ROLE roar_owner;{sql}RESET ROLE;")


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
