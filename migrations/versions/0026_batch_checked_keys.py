"""The foreign keys of a bulk insert checked once per batch, not once per row.

Profiling ``roar import`` of 200,000 new affordance rows after 0025: of 7.8--8.7 s, the two foreign keys of
``roar.action_object`` (action, object) took 2.5 s -- PostgreSQL checks each row by a query of its own, and has
no form for a batch. The merge's plain insert (a batch about objects with no cells yet, one node) now checks
them for the batch: ``roar.referenced_rows_locked`` finds every distinct action and object of the batch and locks
each FOR KEY SHARE, as the row-by-row check does (so none is deleted or renamed before the batch commits), and
the insert then runs with ``session_replication_role = replica``, under which PostgreSQL skips the per-row
check. The setting is local to the insert (restored after it; a failed insert's subtransaction restores it too).
Replica mode skips ordinary triggers as well: the outbox's statement triggers are ``ENABLE ALWAYS`` now, so
the outbox records what a replica's session changes too (the one other effect: a logical replication
subscriber of these tables would record its applied changes, which is what its learner would need). The
row triggers of an insert do not concern the merge (``action_object_validate`` skips its role).

``roar_bulk_writer`` may set the parameter (``GRANT SET ON PARAMETER``, PostgreSQL 15); where the migration may
not grant it (a managed server's non-superuser), or under Citus (whose shards check their own keys), the merge
keeps the per-row check: ``has_parameter_privilege`` decides at each call. The lock function runs as its owner
(FOR KEY SHARE needs UPDATE rights the merge's role does not have) and only ``roar_bulk_writer`` may call it.

Revision ID: 0026
Revises: 0025
Create Date: 2026-12-20
"""

from __future__ import annotations

from alembic import op

revision = "0026"
down_revision = "0025"
branch_labels = None
depends_on = None

HEAD = "CREATE OR REPLACE FUNCTION roar.merge_action_object(actions text[], roles text[], objects text[],\n                                                    relations boolean[], confidences real[], sources text[])\n    RETURNS bigint\n    LANGUAGE plpgsql SECURITY DEFINER\n    SET search_path TO 'pg_catalog', 'pg_temp'\n    SET work_mem TO '64MB'\n    AS $$\n"

NEW_BODY = "DECLARE\n    written bigint;\n    a text[];\n    r text[];\n    o text[];\n    s text[];\n    unchecked boolean;\n    role_before text := pg_catalog.current_setting('session_replication_role');\nBEGIN\n    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),\n        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);\n    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),\n           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)\n    INTO a, r, o, s\n    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);\n\n    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,\n                                     array_agg(g.s) AS s\n                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o\n                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,\n                         roar.action_object_problems(b.a, b.r, b.o, b.s) p\n               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])\n       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role'))\n       OR EXISTS (SELECT 1 FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.o, u.s HAVING count(*) > 1)\n    THEN  -- a cell given twice: the upsert refuses it only when its first copy changed the row, so look\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n    END IF;\n    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));\n\n    BEGIN\n        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (\n               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x\n           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row\n            BEGIN\n                -- the foreign keys checked for the whole batch at once (0026): each action and object it names is\n                -- there, locked FOR KEY SHARE as the check row by row locks it (neither deleted nor renamed until\n                -- this commits); the insert then runs as a replica's, which skips that check, the outbox's\n                -- triggers being ENABLE ALWAYS. Without the right to do so, or a row missing, the check stays.\n                unchecked := pg_catalog.has_parameter_privilege('session_replication_role', 'SET')\n                    AND roar.referenced_rows_locked(ARRAY(SELECT DISTINCT x FROM unnest(a) AS x),\n                                                    ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));\n                IF unchecked THEN\n                    PERFORM pg_catalog.set_config('session_replication_role', 'replica', true);\n                END IF;\n                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)\n                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)\n                ORDER BY u.o, u.a, u.r, u.s;  -- in key order, as the upsert\n                GET DIAGNOSTICS written = ROW_COUNT;\n                IF unchecked THEN\n                    PERFORM pg_catalog.set_config('session_replication_role', role_before, true);\n                END IF;\n                RETURN written;\n            EXCEPTION WHEN unique_violation THEN\n                NULL;  -- nothing of it is left: the upsert below decides\n            END;\n        END IF;\n    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)\n    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)\n    ORDER BY u.o, u.a, u.r, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock\n    ON CONFLICT ON CONSTRAINT action_object_one_per_source\n    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at\n    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);\n    GET DIAGNOSTICS written = ROW_COUNT;\n    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n        RAISE;\n    END;\n    RETURN written;\nEND\n"

OLD_BODY = "DECLARE\n    written bigint;\n    a text[];\n    r text[];\n    o text[];\n    s text[];\nBEGIN\n    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),\n        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);\n    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),\n           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)\n    INTO a, r, o, s\n    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);\n\n    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,\n                                     array_agg(g.s) AS s\n                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o\n                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,\n                         roar.action_object_problems(b.a, b.r, b.o, b.s) p\n               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])\n       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role'))\n       OR EXISTS (SELECT 1 FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.o, u.s HAVING count(*) > 1)\n    THEN  -- a cell given twice: the upsert refuses it only when its first copy changed the row, so look\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n    END IF;\n    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));\n\n    BEGIN\n        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (\n               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x\n           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row\n            BEGIN\n                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)\n                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)\n                ORDER BY u.o, u.a, u.r, u.s;  -- in key order, as the upsert\n                GET DIAGNOSTICS written = ROW_COUNT;\n                RETURN written;\n            EXCEPTION WHEN unique_violation THEN\n                NULL;  -- nothing of it is left: the upsert below decides\n            END;\n        END IF;\n    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)\n    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)\n    ORDER BY u.o, u.a, u.r, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock\n    ON CONFLICT ON CONSTRAINT action_object_one_per_source\n    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at\n    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);\n    GET DIAGNOSTICS written = ROW_COUNT;\n    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n        RAISE;\n    END;\n    RETURN written;\nEND\n"

LOCK = "CREATE FUNCTION roar.referenced_rows_locked(actions text[], objects text[]) RETURNS boolean\n    LANGUAGE sql SECURITY DEFINER\n    SET search_path TO 'pg_catalog', 'pg_temp'\n    AS $$\n    SELECT (SELECT count(*) FROM (SELECT 1 FROM roar.action WHERE name = ANY (actions) FOR KEY SHARE) k)\n               = cardinality(actions)\n       AND (SELECT count(*) FROM (SELECT 1 FROM roar.object WHERE name = ANY (objects) FOR KEY SHARE) k)\n               = cardinality(objects)\n$$"

KINDS = ("action_object", "object_feature", "interaction")
OUTBOX_TRIGGERS = [(kind, f"{kind}_change_{op}") for kind in KINDS for op in ("insert", "update", "delete")]

GRANT = """DO $$
BEGIN
    IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL THEN
        GRANT SET ON PARAMETER session_replication_role TO roar_bulk_writer;
    END IF;
EXCEPTION WHEN insufficient_privilege THEN
    RAISE NOTICE 'roar_bulk_writer may not set session_replication_role: bulk inserts check their keys row by row';
END
$$"""


def _execute(statement: str) -> None:
    op.get_bind().connection.driver_connection.execute(statement)


def _as(role: str, statement: str) -> None:
    """One statement alone, as the owner of what it changes (0022: Citus takes one command per prepared
    statement, and an object changed in one transaction by two roles deadlocks there)."""
    _execute(f"SET LOCAL ROLE {role}")
    _execute(statement)
    _execute("RESET ROLE")


def _merge(body: str) -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER")
    _as("roar_bulk_writer", HEAD + body + "$$;")
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER")


def upgrade() -> None:
    _as("roar_owner", LOCK)
    _as("roar_owner", "REVOKE ALL ON FUNCTION roar.referenced_rows_locked(text[], text[]) FROM PUBLIC")
    _as("roar_owner", "GRANT EXECUTE ON FUNCTION roar.referenced_rows_locked(text[], text[]) TO roar_bulk_writer")
    for kind, trigger in OUTBOX_TRIGGERS:
        _as("roar_owner", f"ALTER TABLE roar.{kind} ENABLE ALWAYS TRIGGER {trigger}")
    _execute(GRANT)
    _merge(NEW_BODY)


def downgrade() -> None:
    _merge(OLD_BODY)
    _execute("DO $$ BEGIN REVOKE SET ON PARAMETER session_replication_role FROM roar_bulk_writer; "
             "EXCEPTION WHEN insufficient_privilege OR undefined_object THEN NULL; END $$")  # fmt: skip
    for kind, trigger in OUTBOX_TRIGGERS:
        _as("roar_owner", f"ALTER TABLE roar.{kind} ENABLE TRIGGER {trigger}")
    _as("roar_owner", "DROP FUNCTION roar.referenced_rows_locked(text[], text[])")
