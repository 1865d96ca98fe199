"""Set-based ingest, second step: one outbox row per large statement, and a merge that diagnoses only a refusal.

Revision ID: 0022
Revises: 0019
Create Date: 2026-12-20

Profiling ``roar import`` of 200,000 affordance rows (issue 26, EXPLAIN ANALYZE of the merge's ``INSERT``
as ``roar_bulk_writer``, load 5-8 on 2 cores) put the time in, largest first:

* the outbox trigger (``roar.record_change``): 5-8 s, writing 200,000 rows into ``roar.change`` with its four
  indexes, after gathering their keys into arrays (the form Citus needs on a shard);
* the insert itself with its three indexes, and the sort that orders the batch by key: 7-12 s;
* the two foreign keys, one query per row and key: 5-6 s;
* ``roar.action_object_problems`` over every row before the insert: 2-3 s, of which its hash aggregate for
  duplicates spilled to disk with the default 4 MB ``work_mem``.

**The outbox.** A statement that changes more than ``roar.outbox_cell_limit()`` rows (1,000) now records one
outbox row for the whole statement: ``keys`` is ``{"rows": n}`` and the new column ``rows`` holds n. A
smaller statement still records one row per changed cell, as before (``rows`` = 1), so a client's or the
API's usual writes keep their per-cell record. What the outbox is for does not change: its readers only ask
whether a table has pending changes and which of them a refit saw (the worker's claim, ``predictions.py``'s
``processed_run``, ``snapshots.py``'s ids, the API's version check on ``max(id)`` and ``txid``); none reads
``keys``. ``roar.freshness.pending_changes`` counted outbox rows; it now sums ``rows``, so it still counts the
observations committed since the last finished run. On a Citus shard the trigger counts its transition table
first and writes the summary row through the coordinator's distributed outbox as before.

**The merge** (``roar.merge_action_object``) no longer runs the whole rule function over every row of a valid
batch. It checks each distinct (action, role, source) of the batch once, with the same rule function
(``roar.action_object_problems``: whether the action is known and declares the role depends on nothing
else), then inserts; an empty object (the ``NOT NULL``), an unknown object name or action slipping in
concurrently (the foreign keys) and a cell given twice (``ON CONFLICT`` refuses to change a row twice) are
refused by the insert itself, and only then does the rule function run over every row, inside the handler, to
name the first bad row exactly as before. A batch whose objects have no cells yet (one index probe per object) is
stored by a plain ``INSERT``: ``ON CONFLICT``'s speculative insertion cost 4-7 s of 200,000 rows. A cell that a
concurrent batch stores meanwhile makes the plain insert fail on the unique key, and the batch is then upserted
as before. Under Citus (``pg_dist_partition`` present) the merge always upserts, as before: the join of the
batch with a distributed table is not what a coordinator should plan per batch. The merges also get 64 MB of ``work_mem`` for their statement, so
the key-order sort and the hash aggregates of a 50,000- or 200,000-row batch stay in memory.
"""

from __future__ import annotations

from alembic import op

revision = "0022"
down_revision = "0021"
branch_labels = None
depends_on = None

MERGES = (
    "roar.merge_action_object(text[], text[], text[], boolean[], real[], text[])",
    "roar.merge_object_feature(text[], text[], boolean[], double precision[], real[], text[])",
    "roar.merge_interaction(text[], text[], text[], text[], real[], text[], jsonb[])",
)

RECORD_CHANGE = """
CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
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
{declare}    changed_keys jsonb[];
    changed_objects text[];
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
{body}    IF TG_OP = 'DELETE' AND TG_ARGV[0] = 'all' THEN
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

NEW_RECORD_BODY = """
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
"""

OLD_RECORD_BODY = """
    EXECUTE format('SELECT array_agg(jsonb_build_object(%s)), array_agg(%s) FROM changed_rows AS r %s',
                   key_list, object_of, row_filter)
        INTO changed_keys, changed_objects;
    INSERT INTO roar.change (table_name, op, keys, object)
    SELECT qualified, TG_OP, u.k, u.o FROM unnest(changed_keys, changed_objects) AS u (k, o);
    GET DIAGNOSTICS recorded = ROW_COUNT;
"""


def _freshness(pending: str) -> str:
    return f"""
CREATE OR REPLACE VIEW roar.freshness AS
 SELECT j.table_name,
    COALESCE(p.pending, (0)::bigint) AS pending_changes,
    p.oldest AS oldest_pending,
    j.last_run,
    r.learner AS last_learner,
    r.finished_at AS last_finished_at,
    j.worker AS claimed_by,
    j.heartbeat_at
   FROM ((roar.refit_job j
     LEFT JOIN roar.model_run r ON ((r.id = j.last_run)))
     LEFT JOIN ( SELECT change.table_name,
            {pending} AS pending,
            min(change.created_at) AS oldest
           FROM roar.change
          WHERE (change.processed_run IS NULL)
          GROUP BY change.table_name) p ON ((p.table_name = j.table_name)));
"""


def _merge_action_object(check: str, insert: str) -> str:
    return f"""
CREATE OR REPLACE FUNCTION roar.merge_action_object(actions text[], roles text[], objects text[],
                                                    relations boolean[], confidences real[], sources text[])
    RETURNS bigint
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    written bigint;
    a text[];
    r text[];
    o text[];
    s text[];
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),
        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);
    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),
           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO a, r, o, s
    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);
{check}
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
{insert}
    RETURN written;
END
$$;
"""


FIRST_PROBLEM = """(
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)
              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1)"""

INSERT = """
    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)
    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s
    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)
    ORDER BY u.a, u.r, u.o, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;"""

OLD_CHECK = f"    PERFORM roar.refuse_batch({FIRST_PROBLEM});"

# the rule function over one representative row of each (action, role, source): whether the action is known and
# declares the role depends on those alone; a blank role is found among the raw roles
NEW_CHECK = f"""
    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,
                                     array_agg(g.s) AS s
                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o
                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,
                         roar.action_object_problems(b.a, b.r, b.o, b.s) p
               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])
       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role')) THEN
        PERFORM roar.refuse_batch({FIRST_PROBLEM});
    END IF;"""

# a batch about new objects only (what an import of new knowledge mostly is), on one node: a plain INSERT, without ON
# CONFLICT's speculative insertion; a cell stored meanwhile by a concurrent batch, or given twice, makes it fall
# back to the upsert (which refuses the latter)
PLAIN_INSERT = """
        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (
               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x
           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row
            BEGIN
                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)
                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s
                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)
                ORDER BY u.a, u.r, u.o, u.s;  -- in key order, as the upsert
                GET DIAGNOSTICS written = ROW_COUNT;
                RETURN written;
            EXCEPTION WHEN unique_violation THEN
                NULL;  -- nothing of it is left: the upsert below decides
            END;
        END IF;"""

# a refusal of the insert (an empty object, a cell given twice, a key gone) is named by the rule function
NEW_INSERT = f"""
    BEGIN{PLAIN_INSERT}{INSERT}
    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN
        PERFORM roar.refuse_batch({FIRST_PROBLEM});
        RAISE;
    END;"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _each_as(role: str, sql: str) -> None:
    """``sql``'s statements, as the owner of what they change, one at a time (none has a body ending a line in
    ``;``). Both matter on Citus: it sends a coordinator table's DDL to the workers as the text it came in and
    refuses a text of several commands ("cannot insert multiple commands into a prepared statement"); and it
    reaches a worker over one connection per role, so an object an earlier migration of the same transaction
    replaced as its owner, replaced now as another role, waits on that connection's uncommitted row (a
    distributed deadlock). The citus tier found both."""
    for statement in (s.strip() for s in sql.split(";\n")):
        if statement:
            _as(role, statement)


def _as(role: str, statement: str) -> None:
    """One statement (a function with its body, say) as ``role``, alone in its text."""
    _execute(f"SET LOCAL ROLE {role}")
    _execute(statement)
    _execute("RESET ROLE")


UPGRADE_OUTBOX = """
    ALTER TABLE roar.change ADD COLUMN rows bigint NOT NULL DEFAULT 1;
    ALTER TABLE roar.change ADD CONSTRAINT change_rows_positive CHECK (rows > 0);
    COMMENT ON COLUMN roar.change.rows IS
        'How many changed knowledge rows this entry stands for: 1 for a cell (keys names it), n for a statement '
        'that changed more than roar.outbox_cell_limit() rows (keys is {"rows": n}).';
    COMMENT ON TABLE roar.change IS
        'Durable outbox, written in the same transaction: one row per changed knowledge row, or one per statement '
        'that changed more than roar.outbox_cell_limit() rows. NOTIFY roar_change only wakes the worker; this '
        'table is the record of work.';
    CREATE FUNCTION roar.outbox_cell_limit() RETURNS bigint
    LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$ SELECT 1000::pg_catalog.int8 $$;
    COMMENT ON FUNCTION roar.outbox_cell_limit() IS
        'The most rows a statement records one outbox row each for; a larger one records one row for all.';
    GRANT EXECUTE ON FUNCTION roar.outbox_cell_limit() TO roar_client, roar_learner, roar_bulk_writer;
"""

DOWNGRADE_OUTBOX = """
    DROP FUNCTION roar.outbox_cell_limit();
    ALTER TABLE roar.change DROP COLUMN rows;
    COMMENT ON TABLE roar.change IS 'Durable outbox: one row per changed knowledge row, written in the same '
        'transaction. NOTIFY roar_change only wakes the worker; this table is the record of work.';
"""


def _work_mem(setting: str) -> str:
    return "".join(f"ALTER FUNCTION {merge} {setting};\n" for merge in MERGES)


def upgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER")  # to replace the functions it owns; revoked at the end
    _each_as("roar_owner", UPGRADE_OUTBOX)
    _as("roar_owner", RECORD_CHANGE.format(declare="    changed bigint;\n", body=NEW_RECORD_BODY.lstrip("\n")))
    _as("roar_owner", _freshness("(sum(change.rows))::bigint"))
    _as("roar_bulk_writer", _merge_action_object(NEW_CHECK, NEW_INSERT))
    _each_as("roar_bulk_writer", _work_mem("SET work_mem = '64MB'"))
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER")


def downgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER")
    _each_as("roar_bulk_writer", _work_mem("RESET work_mem"))
    _as("roar_bulk_writer", _merge_action_object(OLD_CHECK, INSERT))
    _as("roar_owner", _freshness("count(*)"))
    _as("roar_owner", RECORD_CHANGE.format(declare="", body=OLD_RECORD_BODY.lstrip("\n")))
    _each_as("roar_owner", DOWNGRADE_OUTBOX)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER")
