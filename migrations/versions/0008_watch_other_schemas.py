"""roar.watch for tables outside ``public``: the learner also needs to reach the table's schema.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15

``roar.watch`` granted the learner SELECT and UPDATE on the table but not USAGE
on its schema, so a watched table in any schema but ``public`` made every
refit fail ("permission denied for schema"). It now grants USAGE when the
caller may, and otherwise refuses with the statement the schema's owner has
to run.
"""

from __future__ import annotations

from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

UPGRADE = """
SET LOCAL ROLE roar_owner;
CREATE OR REPLACE FUNCTION roar.watch(target regclass, key_columns text[] DEFAULT NULL, value_columns text[] DEFAULT NULL)
RETURNS text LANGUAGE plpgsql AS $$
DECLARE
    keys text[] := key_columns;
    vals text[] := value_columns;
    args text;
    name text;
    op text;
    schema text;
BEGIN
    IF keys IS NULL THEN  -- the primary key, else the NOT NULL text columns
        SELECT array_agg(a.attname ORDER BY a.attnum) INTO keys
        FROM pg_index i JOIN pg_attribute a ON a.attrelid = i.indrelid AND a.attnum = ANY (i.indkey)
        WHERE i.indrelid = target AND i.indisprimary;
        IF keys IS NULL THEN
            SELECT array_agg(attname ORDER BY attnum) INTO keys FROM pg_attribute
            WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND attnotnull
              AND atttypid IN ('text'::regtype, 'varchar'::regtype, 'bpchar'::regtype);
        END IF;
        IF keys IS NULL THEN
            RAISE EXCEPTION 'cannot tell the key columns of %: give a primary key or pass key_columns', target
                USING ERRCODE = 'invalid_parameter_value';
        END IF;
    END IF;
    IF vals IS NULL THEN
        SELECT array_agg(attname ORDER BY attnum) INTO vals FROM pg_attribute
        WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND NOT attname = ANY (keys);
    END IF;
    IF vals IS NULL OR cardinality(vals) = 0 THEN
        RAISE EXCEPTION '% has no value columns to fill', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    IF EXISTS (SELECT 1 FROM unnest(keys || vals) c
               WHERE NOT EXISTS (SELECT 1 FROM pg_attribute a WHERE a.attrelid = target AND a.attname = c
                                 AND a.attnum > 0 AND NOT a.attisdropped)) THEN
        RAISE EXCEPTION 'a named column does not exist in %', target USING ERRCODE = 'undefined_column';
    END IF;
    args := '''all''' || (SELECT string_agg(', ' || quote_literal(k), '' ORDER BY ord)
                          FROM unnest(keys) WITH ORDINALITY AS u(k, ord));
    FOREACH op IN ARRAY ARRAY['INSERT', 'UPDATE', 'DELETE'] LOOP
        IF EXISTS (SELECT 1 FROM pg_trigger WHERE tgrelid = target AND tgname = 'roar_change_' || lower(op)) THEN
            EXECUTE format('DROP TRIGGER %I ON %s', 'roar_change_' || lower(op), target);
        END IF;
        EXECUTE format(
            'CREATE TRIGGER %I AFTER %s ON %s REFERENCING %s TABLE AS changed_rows '
            'FOR EACH STATEMENT EXECUTE FUNCTION roar.record_change(%s)',
            'roar_change_' || lower(op), op, target, CASE op WHEN 'DELETE' THEN 'OLD' ELSE 'NEW' END, args);
    END LOOP;
    SELECT n.nspname INTO schema FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace WHERE c.oid = target;
    IF NOT has_schema_privilege('roar_learner', schema, 'USAGE') THEN
        BEGIN
            EXECUTE format('GRANT USAGE ON SCHEMA %I TO roar_learner', schema);  -- only a warning without the right
        EXCEPTION WHEN insufficient_privilege THEN
            NULL;
        END;
        IF NOT has_schema_privilege('roar_learner', schema, 'USAGE') THEN
            RAISE EXCEPTION 'the learner cannot reach schema % of %, and you may not grant it', schema, target
                USING ERRCODE = 'insufficient_privilege',
                      HINT = format('the schema''s owner can: GRANT USAGE ON SCHEMA %I TO roar_learner', schema);
        END IF;
    END IF;
    EXECUTE format('GRANT SELECT, UPDATE ON %s TO roar_learner', target);
    PERFORM roar.register_watch(target, keys, vals);
    SELECT table_name INTO name FROM roar.watched_table WHERE relation = target;
    RETURN name;
END
$$;
RESET ROLE;
"""

# 0002's definition, restored by the downgrade
DOWNGRADE = """
SET LOCAL ROLE roar_owner;
CREATE OR REPLACE FUNCTION roar.watch(target regclass, key_columns text[] DEFAULT NULL, value_columns text[] DEFAULT NULL)
RETURNS text LANGUAGE plpgsql AS $$
DECLARE
    keys text[] := key_columns;
    vals text[] := value_columns;
    args text;
    name text;
    op text;
BEGIN
    IF keys IS NULL THEN  -- the primary key, else the NOT NULL text columns
        SELECT array_agg(a.attname ORDER BY a.attnum) INTO keys
        FROM pg_index i JOIN pg_attribute a ON a.attrelid = i.indrelid AND a.attnum = ANY (i.indkey)
        WHERE i.indrelid = target AND i.indisprimary;
        IF keys IS NULL THEN
            SELECT array_agg(attname ORDER BY attnum) INTO keys FROM pg_attribute
            WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND attnotnull
              AND atttypid IN ('text'::regtype, 'varchar'::regtype, 'bpchar'::regtype);
        END IF;
        IF keys IS NULL THEN
            RAISE EXCEPTION 'cannot tell the key columns of %: give a primary key or pass key_columns', target
                USING ERRCODE = 'invalid_parameter_value';
        END IF;
    END IF;
    IF vals IS NULL THEN
        SELECT array_agg(attname ORDER BY attnum) INTO vals FROM pg_attribute
        WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND NOT attname = ANY (keys);
    END IF;
    IF vals IS NULL OR cardinality(vals) = 0 THEN
        RAISE EXCEPTION '% has no value columns to fill', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    IF EXISTS (SELECT 1 FROM unnest(keys || vals) c
               WHERE NOT EXISTS (SELECT 1 FROM pg_attribute a WHERE a.attrelid = target AND a.attname = c
                                 AND a.attnum > 0 AND NOT a.attisdropped)) THEN
        RAISE EXCEPTION 'a named column does not exist in %', target USING ERRCODE = 'undefined_column';
    END IF;
    args := '''all''' || (SELECT string_agg(', ' || quote_literal(k), '' ORDER BY ord)
                          FROM unnest(keys) WITH ORDINALITY AS u(k, ord));
    FOREACH op IN ARRAY ARRAY['INSERT', 'UPDATE', 'DELETE'] LOOP
        IF EXISTS (SELECT 1 FROM pg_trigger WHERE tgrelid = target AND tgname = 'roar_change_' || lower(op)) THEN
            EXECUTE format('DROP TRIGGER %I ON %s', 'roar_change_' || lower(op), target);
        END IF;
        EXECUTE format(
            'CREATE TRIGGER %I AFTER %s ON %s REFERENCING %s TABLE AS changed_rows '
            'FOR EACH STATEMENT EXECUTE FUNCTION roar.record_change(%s)',
            'roar_change_' || lower(op), op, target, CASE op WHEN 'DELETE' THEN 'OLD' ELSE 'NEW' END, args);
    END LOOP;
    EXECUTE format('GRANT SELECT, UPDATE ON %s TO roar_learner', target);
    PERFORM roar.register_watch(target, keys, vals);
    SELECT table_name INTO name FROM roar.watched_table WHERE relation = target;
    RETURN name;
END
$$;
RESET ROLE;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
