"""The outbox's trigger functions run only in ROAR's own triggers (an attack found them usable in a client's).

``roar.record_change`` is ``SECURITY DEFINER`` (its owner writes the outbox a client may not) and every client
may execute it: ``roar.watch`` runs as the client and creates the triggers that call it. It reads the statement's
rows from ``changed_rows``, the trigger's transition table. A client's own trigger *without* a transition table
left that name to the search path, whose last entry is the client's ``pg_temp``: a temporary view
``changed_rows`` that calls a client function ran that function as ``roar_owner`` (who could then plant a
trigger on ``roar.model_run`` that ran in the learner's session). Now the function first checks, in
``pg_trigger``, that the trigger firing it declares ``changed_rows`` as its transition table, and that the table
is ROAR's (schema ``roar``, or a shard of one) or watched; otherwise it refuses, naming roar.watch. (The
transition table, where declared, is found before any relation of the search path.)

``roar.categories_changed`` let a client's trigger on any table write two outbox entries per statement (refits
of both relation tables on demand); it now refuses any table outside schema ``roar`` (where no client may
create one; its triggers there are on the taxonomy's three tables).

Revision ID: 0024
Revises: 0023
Create Date: 2026-12-20
"""

from __future__ import annotations

from alembic import op

revision = "0024"
down_revision = "0023"
branch_labels = None
depends_on = None

RECORD_CHANGE = """CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    shard_of text := roar.citus_shard_of(TG_RELID);
    qualified text := coalesce(shard_of, quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME));
    key_list text := (SELECT string_agg(format('%L, r.%I', k, k), ', ') FROM unnest(TG_ARGV[1:]) AS k);
    object_of text := CASE WHEN 'object' = ANY (TG_ARGV[1:]) THEN 'coalesce(r.object::text, '''')' ELSE '''''' END;
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted' AND TG_OP <> 'DELETE'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
    changed bigint;
    changed_keys jsonb[];
    changed_objects text[];
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
    -- only in a trigger roar.watch or a migration made: changed_rows below must be its transition table (without
    -- one, the name is looked up in the client's pg_temp, and whatever relation it names there -- a view calling
    -- the client's function -- would run with this function's owner's rights), on a table ROAR watches or owns
    IF NOT EXISTS (SELECT 1 FROM pg_trigger t WHERE t.tgrelid = TG_RELID AND t.tgname = TG_NAME
                   AND CASE WHEN TG_OP = 'DELETE' THEN t.tgoldtable ELSE t.tgnewtable END = 'changed_rows')
       OR NOT (TG_TABLE_SCHEMA = 'roar' OR shard_of IS NOT NULL
               OR EXISTS (SELECT 1 FROM roar.watched_table w WHERE w.relation = TG_RELID)) THEN
        RAISE EXCEPTION 'roar.record_change runs only in the triggers roar.watch creates, not on %', qualified
            USING ERRCODE = 'insufficient_privilege',
                  HINT = 'to have ROAR learn a table, watch it: SELECT roar.watch(''schema.table'')';
    END IF;
    EXECUTE format('SELECT count(*) FROM changed_rows AS r %s', row_filter) INTO changed;
    IF changed > roar.outbox_cell_limit() THEN
        -- a bulk statement: one row stands for all its cells (migration 0022)
        INSERT INTO roar.change (table_name, op, keys, object, rows)
        VALUES (qualified, TG_OP, jsonb_build_object('rows', changed), '', changed);
        recorded := 1;
    ELSE
        -- the rows are read out of the transition table first: on a shard, Citus plans an INSERT into the
        -- distributed outbox on its own and cannot see the trigger's transition table there ("could not find
        -- named tuplestore")
        EXECUTE format('SELECT array_agg(jsonb_build_object(%s)), array_agg(%s) FROM changed_rows AS r %s',
                       key_list, object_of, row_filter)
            INTO changed_keys, changed_objects;
        INSERT INTO roar.change (table_name, op, keys, object)
        SELECT qualified, TG_OP, u.k, u.o FROM unnest(changed_keys, changed_objects) AS u (k, o);
        GET DIAGNOSTICS recorded = ROW_COUNT;
    END IF;
    IF TG_OP = 'DELETE' AND TG_ARGV[0] = 'all' THEN
        EXECUTE format(
            'DELETE FROM roar.cell_prediction WHERE table_name = %L '
            'AND row_key IN (SELECT jsonb_build_object(%s) FROM changed_rows AS r)', qualified, key_list);
    END IF;
    IF recorded > 0 AND shard_of IS NULL THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;
"""

CATEGORIES_CHANGED = """CREATE OR REPLACE FUNCTION roar.categories_changed() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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
    IF TG_TABLE_SCHEMA <> 'roar' THEN  -- only ROAR's own tables are in its schema (clients may not create there)
        -- a client's trigger on its own table would have the outbox ask for refits at will
        RAISE EXCEPTION 'roar.categories_changed runs only on the taxonomy''s tables, not on %.%', TG_TABLE_SCHEMA,
            TG_TABLE_NAME USING ERRCODE = 'insufficient_privilege';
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

OLD_RECORD_CHANGE = """CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    shard_of text := roar.citus_shard_of(TG_RELID);
    qualified text := coalesce(shard_of, quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME));
    key_list text := (SELECT string_agg(format('%L, r.%I', k, k), ', ') FROM unnest(TG_ARGV[1:]) AS k);
    object_of text := CASE WHEN 'object' = ANY (TG_ARGV[1:]) THEN 'coalesce(r.object::text, '''')' ELSE '''''' END;
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted' AND TG_OP <> 'DELETE'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
    changed bigint;
    changed_keys jsonb[];
    changed_objects text[];
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
    EXECUTE format('SELECT count(*) FROM changed_rows AS r %s', row_filter) INTO changed;
    IF changed > roar.outbox_cell_limit() THEN
        -- a bulk statement: one row stands for all its cells (migration 0022)
        INSERT INTO roar.change (table_name, op, keys, object, rows)
        VALUES (qualified, TG_OP, jsonb_build_object('rows', changed), '', changed);
        recorded := 1;
    ELSE
        -- the rows are read out of the transition table first: on a shard, Citus plans an INSERT into the
        -- distributed outbox on its own and cannot see the trigger's transition table there ("could not find
        -- named tuplestore")
        EXECUTE format('SELECT array_agg(jsonb_build_object(%s)), array_agg(%s) FROM changed_rows AS r %s',
                       key_list, object_of, row_filter)
            INTO changed_keys, changed_objects;
        INSERT INTO roar.change (table_name, op, keys, object)
        SELECT qualified, TG_OP, u.k, u.o FROM unnest(changed_keys, changed_objects) AS u (k, o);
        GET DIAGNOSTICS recorded = ROW_COUNT;
    END IF;
    IF TG_OP = 'DELETE' AND TG_ARGV[0] = 'all' THEN
        EXECUTE format(
            'DELETE FROM roar.cell_prediction WHERE table_name = %L '
            'AND row_key IN (SELECT jsonb_build_object(%s) FROM changed_rows AS r)', qualified, key_list);
    END IF;
    IF recorded > 0 AND shard_of IS NULL THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;
"""

OLD_CATEGORIES_CHANGED = """CREATE OR REPLACE FUNCTION roar.categories_changed() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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


def _as_owner(statement: str) -> None:
    """One statement alone, as the functions' owner (on Citus a function replaced earlier in the transaction by
    its owner, replaced now as another role, deadlocks: 0022 explains)."""
    conn = op.get_bind().connection.driver_connection
    conn.execute("SET LOCAL ROLE roar_owner")
    conn.execute(statement)
    conn.execute("RESET ROLE")


def upgrade() -> None:
    _as_owner(RECORD_CHANGE)
    _as_owner(CATEGORIES_CHANGED)


def downgrade() -> None:
    _as_owner(OLD_RECORD_CHANGE)
    _as_owner(OLD_CATEGORIES_CHANGED)
