"""Writes in the order of the table's keys: ``roar.action_object``'s unique key leads with the object.

The table had three b-tree indexes: the primary key (object, id), a lookup (object, action, role) and the unique
(action, role, object, source) that ``ON CONFLICT`` uses. A batch sorted for the one was in random order for
the other: inserting 200,000 typed rows into a bare copy of the table took 2.8--3.0 s with the three, against
1.3--1.4 s with two whose orders agree (the unique key as (object, action, role, source), the lookup dropped).
The unique key in that order serves every lookup the lookup index served (all of ROAR's reads of the table name
the object: the API's per-object pages, the learner's joins on the whole key), and under Citus it leads with the
distribution column. The merge now sorts its rows by (object, action, role, source): both indexes are appended
to in order, and concurrent batches still lock the cells they share in one order. The body is
``roar/db/merge_action_object.sql`` at this revision (``tests/db/test_table_sql.py`` checks it).

Revision ID: 0025
Revises: 0024
Create Date: 2026-12-20
"""

from __future__ import annotations

from alembic import op

revision = "0025"
down_revision = "0024"
branch_labels = None
depends_on = None

HEAD = "CREATE OR REPLACE FUNCTION roar.merge_action_object(actions text[], roles text[], objects text[],\n                                                    relations boolean[], confidences real[], sources text[])\n    RETURNS bigint\n    LANGUAGE plpgsql SECURITY DEFINER\n    SET search_path TO 'pg_catalog', 'pg_temp'\n    SET work_mem TO '64MB'\n    AS $$\n"

NEW_BODY = "DECLARE\n    written bigint;\n    a text[];\n    r text[];\n    o text[];\n    s text[];\nBEGIN\n    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),\n        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);\n    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),\n           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)\n    INTO a, r, o, s\n    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);\n\n    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,\n                                     array_agg(g.s) AS s\n                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o\n                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,\n                         roar.action_object_problems(b.a, b.r, b.o, b.s) p\n               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])\n       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role'))\n       OR EXISTS (SELECT 1 FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.o, u.s HAVING count(*) > 1)\n    THEN  -- a cell given twice: the upsert refuses it only when its first copy changed the row, so look\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n    END IF;\n    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));\n\n    BEGIN\n        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (\n               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x\n           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row\n            BEGIN\n                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)\n                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)\n                ORDER BY u.o, u.a, u.r, u.s;  -- in key order, as the upsert\n                GET DIAGNOSTICS written = ROW_COUNT;\n                RETURN written;\n            EXCEPTION WHEN unique_violation THEN\n                NULL;  -- nothing of it is left: the upsert below decides\n            END;\n        END IF;\n    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)\n    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)\n    ORDER BY u.o, u.a, u.r, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock\n    ON CONFLICT ON CONSTRAINT action_object_one_per_source\n    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at\n    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);\n    GET DIAGNOSTICS written = ROW_COUNT;\n    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n        RAISE;\n    END;\n    RETURN written;\nEND\n"

OLD_BODY = "DECLARE\n    written bigint;\n    a text[];\n    r text[];\n    o text[];\n    s text[];\nBEGIN\n    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),\n        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);\n    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),\n           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)\n    INTO a, r, o, s\n    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);\n\n    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,\n                                     array_agg(g.s) AS s\n                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o\n                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,\n                         roar.action_object_problems(b.a, b.r, b.o, b.s) p\n               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])\n       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role'))\n       OR EXISTS (SELECT 1 FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.o, u.s HAVING count(*) > 1)\n    THEN  -- a cell given twice: the upsert refuses it only when its first copy changed the row, so look\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n    END IF;\n    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));\n\n    BEGIN\n        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (\n               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x\n           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row\n            BEGIN\n                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)\n                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)\n                ORDER BY u.a, u.r, u.o, u.s;  -- in key order, as the upsert\n                GET DIAGNOSTICS written = ROW_COUNT;\n                RETURN written;\n            EXCEPTION WHEN unique_violation THEN\n                NULL;  -- nothing of it is left: the upsert below decides\n            END;\n        END IF;\n    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)\n    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s\n    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)\n    ORDER BY u.a, u.r, u.o, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock\n    ON CONFLICT ON CONSTRAINT action_object_one_per_source\n    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at\n    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);\n    GET DIAGNOSTICS written = ROW_COUNT;\n    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN\n        PERFORM roar.refuse_batch((\n        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))\n        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)\n              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));\n        RAISE;\n    END;\n    RETURN written;\nEND\n"

NEW_KEY = "(object, action, role, source)"
OLD_KEY = "(action, role, object, source)"


def _execute(statement: str) -> None:
    op.get_bind().connection.driver_connection.execute(statement)


def _as_owner(statement: str) -> None:
    """One statement alone, as the owner of what it changes (Citus: a prepared statement holds one command, and
    an object changed earlier in the transaction by its owner and now by another role deadlocks; 0022)."""
    _execute("SET LOCAL ROLE roar_owner")
    _execute(statement)
    _execute("RESET ROLE")


def _merge(body: str) -> None:
    """The merge, as its owner roar_bulk_writer (0021 to 0023 replaced it so)."""
    _execute("GRANT roar_bulk_writer TO CURRENT_USER")
    _execute("SET LOCAL ROLE roar_bulk_writer")
    _execute(HEAD + body + "$$;")
    _execute("RESET ROLE")
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER")


def _key(columns: str) -> None:
    _as_owner("ALTER TABLE roar.action_object DROP CONSTRAINT action_object_one_per_source")
    _as_owner(f"ALTER TABLE roar.action_object ADD CONSTRAINT action_object_one_per_source UNIQUE NULLS NOT DISTINCT {columns}")


def upgrade() -> None:
    _key(NEW_KEY)
    _as_owner("DROP INDEX roar.action_object_lookup")
    _merge(NEW_BODY)


def downgrade() -> None:
    _merge(OLD_BODY)
    _as_owner("CREATE INDEX action_object_lookup ON roar.action_object (object, action, role)")
    _key(OLD_KEY)
