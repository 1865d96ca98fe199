"""Least privilege: no client code ever runs with the learner's rights; the learner writes predictions only.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15

Two ways for ``roar_client`` to act as ``roar_learner`` were found, both
running code the client wrote inside the learner's session:

* **A trigger (or an RLS policy, a CHECK calling a function, an operator of a
  domain type ...) on the client's own watched table.** The worker read and
  updated watched tables as the learner, so that code ran with the learner's
  rights: it could forge predictions, write observations that never reached
  the outbox, and rewrite ``roar.model_run``. Now the learner has no right on
  any user table. It reads and fills them only through
  ``roar.read_watched`` and ``roar.fill_watched``, SECURITY DEFINER functions
  owned by ``roar_filler`` -- a role nobody can log in as, holding SELECT and
  UPDATE on the watched tables and nothing else worth having. Code the client
  attached to its table runs as ``roar_filler`` and cannot ``SET ROLE`` out of
  a security-definer function.
* **A better-matching overload of a built-in function in ``public``** (e.g.
  ``public.format(text, text, text, text)`` beats the variadic
  ``pg_catalog.format``), picked up by ROAR's triggers when they ran in the
  learner's session. Every function of the ``roar`` schema now runs with
  ``search_path = pg_catalog, pg_temp``, whoever calls it, and the learner's
  own sessions start with that search path (and a ``lock_timeout``, so a
  client holding a lock on its table cannot stall the worker forever).

And the learner, the one role whose writes are not recorded in the outbox,
may now write predictions only: an observation written as ``roar_learner``
is refused (a superuser is still trusted).

Also: ``roar.unwatch`` takes a name and works for a table that has been
dropped (the worker used to spin on it); ``roar.register_watch`` checks the
columns and that the keys are unique (a table without a unique key made every
refit fail); the registry refuses to take away roles, effects or an arity
that stored knowledge uses; a prediction cannot be moved to another cell,
and a correction of a cell that already has an observation from the same
source says so instead of failing on the unique key.
"""

from __future__ import annotations

from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

ROLES = """
DO $$
BEGIN
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'roar_filler') THEN
        CREATE ROLE roar_filler NOLOGIN;
    END IF;
    EXECUTE format('ALTER ROLE roar_learner IN DATABASE %I SET search_path = pg_catalog, pg_temp', current_database());
    EXECUTE format('ALTER ROLE roar_learner IN DATABASE %I SET lock_timeout = ''5s''', current_database());
END
$$;
GRANT roar_filler TO CURRENT_USER;  -- to hand it the functions below; revoked at the end
"""

FILLER_RIGHTS = """
GRANT USAGE ON SCHEMA roar TO roar_filler;
GRANT SELECT ON roar.watched_table, roar.cell_prediction TO roar_filler;
GRANT CREATE ON SCHEMA roar TO roar_filler;  -- to own the functions below; revoked once they exist
"""

FILLER_FUNCTIONS = """
-- The rows of a watched table (its key and value columns) as JSON, read as roar_filler.
-- search_path includes public: the owner's triggers and policies on the table run in here, as roar_filler, and
-- may name the owner's tables there; whatever they do, they do with roar_filler's rights only.
CREATE FUNCTION roar.read_watched(target regclass) RETURNS SETOF jsonb
LANGUAGE plpgsql STABLE SECURITY DEFINER SET search_path = pg_catalog, public, pg_temp AS $$
DECLARE
    watched roar.watched_table;
BEGIN
    SELECT * INTO watched FROM roar.watched_table WHERE relation = target;
    IF NOT FOUND THEN
        RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    RETURN QUERY EXECUTE format('SELECT jsonb_build_object(%s) FROM %s t',
        (SELECT string_agg(format('%L, t.%I', c, c), ', ') FROM unnest(watched.key_columns || watched.value_columns) c),
        target);
END
$$;

-- Predictions [{row_key, column_name, value}, ...] into a watched table, as roar_filler: a cell is written
-- only while it is NULL or still holds the value ROAR wrote there last (roar.cell_prediction); a different
-- value is a client's observation and is never overwritten. Returns how many cells were written.
CREATE FUNCTION roar.fill_watched(target regclass, predictions jsonb) RETURNS bigint
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, public, pg_temp AS $$
DECLARE
    watched roar.watched_table;
    match text;
    col text;
    kind text;
    n bigint;
    written bigint := 0;
BEGIN
    SELECT * INTO watched FROM roar.watched_table WHERE relation = target;
    IF NOT FOUND THEN
        RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    SELECT string_agg(format('t.%I = (p.row_key ->> %L)::%s', a.attname, a.attname,
                             format_type(a.atttypid, a.atttypmod)), ' AND ')
    INTO match FROM pg_attribute a WHERE a.attrelid = target AND a.attname = ANY (watched.key_columns);
    FOREACH col IN ARRAY watched.value_columns LOOP
        SELECT format_type(a.atttypid, a.atttypmod) INTO kind FROM pg_attribute a
        WHERE a.attrelid = target AND a.attname = col;
        EXECUTE format(
            'UPDATE %s t SET %I = (p.value #>> ''{}'')::%s '
            'FROM jsonb_to_recordset($1) AS p(row_key jsonb, column_name text, value jsonb) '
            'WHERE p.column_name = %L AND %s AND (t.%I IS NULL OR EXISTS (SELECT 1 FROM roar.cell_prediction c '
            'WHERE c.table_name = %L AND c.row_key = p.row_key AND c.column_name = p.column_name '
            'AND c.value = to_jsonb(t.%I)))',
            target, col, kind, col, match, col, watched.table_name, col) USING predictions;
        GET DIAGNOSTICS n = ROW_COUNT;
        written := written + n;
    END LOOP;
    RETURN written;
END
$$;
REVOKE ALL ON FUNCTION roar.read_watched(regclass), roar.fill_watched(regclass, jsonb) FROM PUBLIC;
GRANT EXECUTE ON FUNCTION roar.read_watched(regclass), roar.fill_watched(regclass, jsonb) TO roar_learner;
"""

WATCH = """
CREATE OR REPLACE FUNCTION roar.register_watch(target regclass, keys text[], vals text[]) RETURNS void
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    owner oid;
    name text;
BEGIN
    SELECT relowner INTO owner FROM pg_class WHERE oid = target;
    IF owner IS NULL OR NOT pg_has_role(session_user, owner, 'USAGE') THEN
        RAISE EXCEPTION 'only the owner of % may watch it', target USING ERRCODE = 'insufficient_privilege';
    END IF;
    IF keys IS NULL OR vals IS NULL OR cardinality(keys) = 0 OR cardinality(vals) = 0
       OR EXISTS (SELECT 1 FROM unnest(keys || vals) c WHERE NOT EXISTS (
                  SELECT 1 FROM pg_attribute a WHERE a.attrelid = target AND a.attname = c
                  AND a.attnum > 0 AND NOT a.attisdropped)) THEN
        RAISE EXCEPTION 'a named column does not exist in %, or none is named', target
            USING ERRCODE = 'undefined_column';
    END IF;
    IF NOT EXISTS (SELECT 1 FROM pg_index i WHERE i.indrelid = target AND i.indisunique AND i.indpred IS NULL
                   AND i.indexprs IS NULL AND (SELECT array_agg(a.attname::text) FROM pg_attribute a
                                              WHERE a.attrelid = target AND a.attnum = ANY (i.indkey)) <@ keys) THEN
        RAISE EXCEPTION 'the key columns (%) of % do not identify a row', array_to_string(keys, ', '), target
            USING ERRCODE = 'invalid_parameter_value',
                  HINT = 'give the table a primary key, or a unique index on the key columns';
    END IF;
    SELECT quote_ident(n.nspname) || '.' || quote_ident(c.relname) INTO name
    FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace WHERE c.oid = target;
    INSERT INTO roar.watched_table (table_name, relation, key_columns, value_columns)
    VALUES (name, target, keys, vals)
    ON CONFLICT (table_name) DO UPDATE SET key_columns = EXCLUDED.key_columns, value_columns = EXCLUDED.value_columns;
    INSERT INTO roar.refit_job (table_name, kind) VALUES (name, 'watched') ON CONFLICT (table_name) DO NOTHING;
    INSERT INTO roar.change (table_name, op, keys) VALUES (name, 'INSERT', '{}');  -- a first fill
    PERFORM pg_notify('roar_change', name);
END
$$;

-- forgets a watched table: the caller must own it, unless it no longer exists (a dropped table is nobody's)
CREATE OR REPLACE FUNCTION roar.unregister_watch(target regclass) RETURNS void
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    owner oid;
    name text;
BEGIN
    SELECT relowner INTO owner FROM pg_class WHERE oid = target;
    IF owner IS NOT NULL AND NOT pg_has_role(session_user, owner, 'USAGE') THEN
        RAISE EXCEPTION 'only the owner of % may unwatch it', target USING ERRCODE = 'insufficient_privilege';
    END IF;
    SELECT table_name INTO name FROM roar.watched_table WHERE relation = target;
    DELETE FROM roar.change WHERE table_name = name;
    DELETE FROM roar.refit_job WHERE table_name = name;
    DELETE FROM roar.watched_table WHERE table_name = name;  -- cascades to cell_prediction
END
$$;

CREATE OR REPLACE FUNCTION roar.watch(target regclass, key_columns text[] DEFAULT NULL, value_columns text[] DEFAULT NULL)
RETURNS text LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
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
    IF NOT has_schema_privilege('roar_filler', schema, 'USAGE') THEN
        BEGIN
            EXECUTE format('GRANT USAGE ON SCHEMA %I TO roar_filler', schema);  -- only a warning without the right
        EXCEPTION WHEN insufficient_privilege THEN
            NULL;
        END;
        IF NOT has_schema_privilege('roar_filler', schema, 'USAGE') THEN
            RAISE EXCEPTION 'the learner cannot reach schema % of %, and you may not grant it', schema, target
                USING ERRCODE = 'insufficient_privilege',
                      HINT = format('the schema''s owner can: GRANT USAGE ON SCHEMA %I TO roar_filler', schema);
        END IF;
    END IF;
    EXECUTE format('GRANT SELECT, UPDATE ON %s TO roar_filler', target);
    PERFORM roar.register_watch(target, keys, vals);
    SELECT table_name INTO name FROM roar.watched_table WHERE relation = target;
    RETURN name;
END
$$;
COMMENT ON FUNCTION roar.watch(regclass, text[], text[]) IS
    'Make a table intelligent: its NULL value cells are filled by the learner (keys default to the primary key).';

DROP FUNCTION roar.unwatch(regclass);
CREATE FUNCTION roar.unwatch(target text) RETURNS void LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    rel regclass := to_regclass(target);
    registered regclass;
    op text;
BEGIN
    IF rel IS NULL THEN  -- dropped since it was watched: only the registration is left
        SELECT w.relation INTO registered FROM roar.watched_table w
        WHERE w.table_name = target OR w.table_name = 'public.' || target;
        IF NOT FOUND THEN
            RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
        END IF;
        PERFORM roar.unregister_watch(registered);
        RETURN;
    END IF;
    IF NOT EXISTS (SELECT 1 FROM roar.watched_table WHERE relation = rel) THEN
        RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    FOREACH op IN ARRAY ARRAY['insert', 'update', 'delete'] LOOP
        IF EXISTS (SELECT 1 FROM pg_trigger WHERE tgrelid = rel AND tgname = 'roar_change_' || op) THEN
            EXECUTE format('DROP TRIGGER %I ON %s', 'roar_change_' || op, rel);
        END IF;
    END LOOP;
    EXECUTE format('REVOKE SELECT, UPDATE ON %s FROM roar_filler', rel);
    PERFORM roar.unregister_watch(rel);
END
$$;
COMMENT ON FUNCTION roar.unwatch(text) IS 'Remove everything roar.watch added to a table (also when it was dropped).';
GRANT EXECUTE ON FUNCTION roar.unwatch(text) TO roar_client;
"""

# the tables watched before this migration: their learner grants go to the filler
REGRANT = """
DO $$
DECLARE
    w roar.watched_table;
BEGIN
    FOR w IN SELECT * FROM roar.watched_table LOOP
        EXECUTE format('GRANT USAGE ON SCHEMA %I TO roar_filler',
                       (SELECT n.nspname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
                        WHERE c.oid = w.relation));
        EXECUTE format('GRANT SELECT, UPDATE ON %s TO roar_filler', w.relation);
        EXECUTE format('REVOKE SELECT, UPDATE ON %s FROM roar_learner', w.relation);
    END LOOP;
END
$$;
"""

RULES = """
-- the learner writes predictions only (its writes are the one kind the outbox does not record)
CREATE OR REPLACE FUNCTION roar.decide_provenance(
    op text, cell text, value_changed boolean,
    new_source text, new_run bigint, new_confidence real,
    old_source text, old_run bigint, old_confidence real)
RETURNS roar.provenance LANGUAGE plpgsql STABLE AS $$
DECLARE
    superuser boolean := (SELECT rolsuper FROM pg_roles WHERE rolname = current_user);
BEGIN
    IF new_source IS NULL OR NOT new_source = ANY (roar.sources()) THEN
        PERFORM roar.raise_problem('unknown_source', ARRAY[coalesce(new_source, 'NULL')]);
    END IF;
    IF superuser THEN
        RETURN ROW(new_source, CASE WHEN new_source = 'predicted' THEN new_run END, new_confidence);
    END IF;
    IF pg_has_role(current_user, 'roar_learner', 'MEMBER') THEN
        IF new_source <> 'predicted' THEN
            RAISE EXCEPTION 'roar_learner writes predictions only (cell %, source %)', cell, new_source
                USING ERRCODE = 'insufficient_privilege';
        END IF;
        RETURN ROW(new_source, new_run, new_confidence);
    END IF;
    IF op = 'UPDATE' AND old_source = 'predicted' THEN
        IF new_run IS NOT NULL AND new_run IS DISTINCT FROM old_run THEN
            RAISE EXCEPTION 'only roar_learner may write model_run (cell %)', cell
                USING ERRCODE = 'insufficient_privilege';
        END IF;
        IF NOT value_changed AND new_source = 'predicted' THEN
            RAISE EXCEPTION 'this UPDATE changes neither the value nor the source of the prediction for %', cell
                USING ERRCODE = 'check_violation',
                      HINT = 'to correct a prediction change its value; to confirm it SET source = ''observed''; '
                             'to leave predictions alone add AND source <> ''predicted'' to the WHERE clause';
        END IF;
        -- a correction or a confirmation: an observation, certain unless the statement said otherwise
        RETURN ROW(CASE WHEN new_source = 'predicted' THEN 'observed' ELSE new_source END, NULL::bigint,
                   CASE WHEN new_confidence IS DISTINCT FROM old_confidence THEN new_confidence ELSE 1 END);
    END IF;
    IF new_source = 'predicted' OR new_run IS NOT NULL THEN
        RAISE EXCEPTION 'only roar_learner may write predictions (source = ''predicted'' or model_run)'
            USING ERRCODE = 'insufficient_privilege',
                  HINT = 'store observations with source ' || array_to_string(roar.observation_sources(), ', ');
    END IF;
    RETURN ROW(new_source, NULL::bigint, new_confidence);
END
$$;

-- A client's UPDATE of a predicted row may change its value or source, never its cell (checked before the
-- validation trigger, on cleaned names); and where the cell already has an observation from the row's new
-- source, that row is the one to update (checked after it, once the new source is decided). Triggers fire in
-- name order: *_guard_prediction_move < *_validate < *_validate_prediction_clash. TG_ARGV: the check, then
-- the key columns.
CREATE FUNCTION roar.guard_prediction_update() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    keys text[] := TG_ARGV[1:]::text[];
    found boolean;
    cell text;
BEGIN
    IF pg_has_role(current_user, 'roar_learner', 'MEMBER') THEN
        RETURN NEW;
    END IF;
    IF TG_ARGV[0] = 'move' THEN
        EXECUTE format('SELECT %s',
                       (SELECT string_agg(format('roar.clean_name($1.%I::text) IS DISTINCT FROM roar.clean_name($2.%I::text)',
                                                 k, k), ' OR ') FROM unnest(keys) k))
            INTO found USING OLD, NEW;
    ELSE
        EXECUTE format('SELECT EXISTS (SELECT 1 FROM %s o WHERE %s AND o.source = $1.source AND o.id <> $1.id)',
                       TG_RELID::regclass,
                       (SELECT string_agg(format('o.%I IS NOT DISTINCT FROM $1.%I', k, k), ' AND ') FROM unnest(keys) k))
            INTO found USING NEW;
    END IF;
    IF NOT found THEN
        RETURN NEW;
    END IF;
    EXECUTE format('SELECT concat_ws(''/'', %s)',
                   (SELECT string_agg(format('coalesce($1.%I::text, ''-'')', k), ', ') FROM unnest(keys) k))
        INTO cell USING NEW;
    IF TG_ARGV[0] = 'move' THEN
        RAISE EXCEPTION 'a prediction cannot be moved to another cell (%)', cell
            USING ERRCODE = 'check_violation',
                  HINT = 'renaming an object or action that has predictions: delete its predicted rows first '
                         '(the next refit predicts them again)';
    END IF;
    RAISE EXCEPTION 'the cell % already has an observation from that source: update that row instead', cell
        USING ERRCODE = 'unique_violation', HINT = 'the prediction beside it is removed by the next refit';
END
$$;
CREATE TRIGGER action_object_guard_prediction_move BEFORE UPDATE ON roar.action_object
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('move', 'action', 'role', 'object');
CREATE TRIGGER action_object_validate_prediction_clash BEFORE UPDATE ON roar.action_object
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('clash', 'action', 'role', 'object');
CREATE TRIGGER object_feature_guard_prediction_move BEFORE UPDATE ON roar.object_feature
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('move', 'object', 'feature');
CREATE TRIGGER object_feature_validate_prediction_clash BEFORE UPDATE ON roar.object_feature
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('clash', 'object', 'feature');
CREATE TRIGGER interaction_guard_prediction_move BEFORE UPDATE ON roar.interaction
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('move', 'action', 'object', 'other_object');
CREATE TRIGGER interaction_validate_prediction_clash BEFORE UPDATE ON roar.interaction
    FOR EACH ROW WHEN (OLD.source = 'predicted')
    EXECUTE FUNCTION roar.guard_prediction_update('clash', 'action', 'object', 'other_object');
"""

REGISTRY_GUARD = """
-- The registry may not take away what stored knowledge uses: a role, an effect, the arity of an action.
CREATE FUNCTION roar.guard_action_update() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    used text;
BEGIN
    SELECT DISTINCT role INTO used FROM roar.action_object
    WHERE action = OLD.name AND role IS NOT NULL AND NOT role = ANY (NEW.roles) LIMIT 1;
    IF FOUND THEN
        RAISE EXCEPTION 'action "%" keeps role "%": stored knowledge uses it', OLD.name, used
            USING ERRCODE = 'foreign_key_violation', HINT = 'delete those rows first';
    END IF;
    SELECT DISTINCT effect INTO used FROM roar.interaction
    WHERE action = OLD.name AND effect IS NOT NULL AND NOT effect = ANY (NEW.effects) LIMIT 1;
    IF FOUND THEN
        RAISE EXCEPTION 'action "%" keeps effect "%": stored knowledge uses it', OLD.name, used
            USING ERRCODE = 'foreign_key_violation', HINT = 'delete those rows first';
    END IF;
    IF NEW.arity <> OLD.arity AND EXISTS (SELECT 1 FROM roar.interaction WHERE action = OLD.name) THEN
        RAISE EXCEPTION 'action "%" keeps arity %: stored interactions use it', OLD.name, OLD.arity
            USING ERRCODE = 'foreign_key_violation', HINT = 'delete those rows first';
    END IF;
    RETURN NEW;
END
$$;
CREATE TRIGGER action_keeps_what_is_used BEFORE UPDATE OF roles, effects, arity ON roar.action
    FOR EACH ROW EXECUTE FUNCTION roar.guard_action_update();
"""

SEARCH_PATHS = """
-- every function of the roar schema resolves names as ROAR wrote them, whoever calls it
DO $$
DECLARE
    f regprocedure;
BEGIN
    FOR f IN SELECT p.oid FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace
             WHERE n.nspname = 'roar' AND NOT EXISTS (
                 SELECT 1 FROM unnest(coalesce(p.proconfig, '{}')) c WHERE c LIKE 'search_path=%')
    LOOP
        EXECUTE format('ALTER FUNCTION %s SET search_path = pg_catalog, pg_temp', f);
    END LOOP;
END
$$;
"""

# What 0009 replaced (0002's watch registry, 0008's roar.watch, 0007's provenance rule), for the downgrade
DOWNGRADE = """
DROP TRIGGER action_keeps_what_is_used ON roar.action;
DROP FUNCTION roar.guard_action_update();
DROP TRIGGER action_object_guard_prediction_move ON roar.action_object;
DROP TRIGGER action_object_validate_prediction_clash ON roar.action_object;
DROP TRIGGER object_feature_guard_prediction_move ON roar.object_feature;
DROP TRIGGER object_feature_validate_prediction_clash ON roar.object_feature;
DROP TRIGGER interaction_guard_prediction_move ON roar.interaction;
DROP TRIGGER interaction_validate_prediction_clash ON roar.interaction;
DROP FUNCTION roar.guard_prediction_update();
DROP FUNCTION roar.unwatch(text);
CREATE OR REPLACE FUNCTION roar.register_watch(target regclass, keys text[], vals text[]) RETURNS void
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    owner oid;
    name text;
BEGIN
    SELECT relowner INTO owner FROM pg_class WHERE oid = target;
    IF NOT pg_has_role(session_user, owner, 'USAGE') THEN
        RAISE EXCEPTION 'only the owner of % may watch it', target USING ERRCODE = 'insufficient_privilege';
    END IF;
    SELECT quote_ident(n.nspname) || '.' || quote_ident(c.relname) INTO name
    FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace WHERE c.oid = target;
    INSERT INTO roar.watched_table (table_name, relation, key_columns, value_columns)
    VALUES (name, target, keys, vals)
    ON CONFLICT (table_name) DO UPDATE SET key_columns = EXCLUDED.key_columns, value_columns = EXCLUDED.value_columns;
    INSERT INTO roar.refit_job (table_name, kind) VALUES (name, 'watched') ON CONFLICT (table_name) DO NOTHING;
    INSERT INTO roar.change (table_name, op, keys) VALUES (name, 'INSERT', '{}');  -- a first fill
    PERFORM pg_notify('roar_change', name);
END
$$;

CREATE OR REPLACE FUNCTION roar.unregister_watch(target regclass) RETURNS void
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    owner oid;
    name text;
BEGIN
    SELECT relowner INTO owner FROM pg_class WHERE oid = target;
    IF NOT pg_has_role(session_user, owner, 'USAGE') THEN
        RAISE EXCEPTION 'only the owner of % may unwatch it', target USING ERRCODE = 'insufficient_privilege';
    END IF;
    SELECT table_name INTO name FROM roar.watched_table WHERE relation = target;
    DELETE FROM roar.change WHERE table_name = name;
    DELETE FROM roar.refit_job WHERE table_name = name;
    DELETE FROM roar.watched_table WHERE table_name = name;  -- cascades to cell_prediction
END
$$;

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

CREATE FUNCTION roar.unwatch(target regclass) RETURNS void LANGUAGE plpgsql AS $$
DECLARE
    op text;
BEGIN
    IF NOT EXISTS (SELECT 1 FROM roar.watched_table WHERE relation = target) THEN
        RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    FOREACH op IN ARRAY ARRAY['insert', 'update', 'delete'] LOOP
        IF EXISTS (SELECT 1 FROM pg_trigger WHERE tgrelid = target AND tgname = 'roar_change_' || op) THEN
            EXECUTE format('DROP TRIGGER %I ON %s', 'roar_change_' || op, target);
        END IF;
    END LOOP;
    EXECUTE format('REVOKE SELECT, UPDATE ON %s FROM roar_learner', target);
    PERFORM roar.unregister_watch(target);
END
$$;

CREATE OR REPLACE FUNCTION roar.decide_provenance(
    op text, cell text, value_changed boolean,
    new_source text, new_run bigint, new_confidence real,
    old_source text, old_run bigint, old_confidence real)
RETURNS roar.provenance LANGUAGE plpgsql STABLE AS $$
BEGIN
    IF new_source IS NULL OR NOT new_source = ANY (roar.sources()) THEN
        PERFORM roar.raise_problem('unknown_source', ARRAY[coalesce(new_source, 'NULL')]);
    END IF;
    IF pg_has_role(current_user, 'roar_learner', 'MEMBER') THEN
        RETURN ROW(new_source, CASE WHEN new_source = 'predicted' THEN new_run END, new_confidence);
    END IF;
    IF op = 'UPDATE' AND old_source = 'predicted' THEN
        IF new_run IS NOT NULL AND new_run IS DISTINCT FROM old_run THEN
            RAISE EXCEPTION 'only roar_learner may write model_run (cell %)', cell
                USING ERRCODE = 'insufficient_privilege';
        END IF;
        IF NOT value_changed AND new_source = 'predicted' THEN
            RAISE EXCEPTION 'this UPDATE changes neither the value nor the source of the prediction for %', cell
                USING ERRCODE = 'check_violation',
                      HINT = 'to correct a prediction change its value; to confirm it SET source = ''observed''; '
                             'to leave predictions alone add AND source <> ''predicted'' to the WHERE clause';
        END IF;
        -- a correction or a confirmation: an observation, certain unless the statement said otherwise
        RETURN ROW(CASE WHEN new_source = 'predicted' THEN 'observed' ELSE new_source END, NULL::bigint,
                   CASE WHEN new_confidence IS DISTINCT FROM old_confidence THEN new_confidence ELSE 1 END);
    END IF;
    IF new_source = 'predicted' OR new_run IS NOT NULL THEN
        RAISE EXCEPTION 'only roar_learner may write predictions (source = ''predicted'' or model_run)'
            USING ERRCODE = 'insufficient_privilege',
                  HINT = 'store observations with source ' || array_to_string(roar.observation_sources(), ', ');
    END IF;
    RETURN ROW(new_source, NULL::bigint, new_confidence);
END
$$;
GRANT EXECUTE ON FUNCTION roar.unwatch(regclass) TO roar_client;
DO $$
DECLARE
    f regprocedure;
BEGIN
    FOR f IN SELECT p.oid FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace
             WHERE n.nspname = 'roar' AND NOT p.prosecdef LOOP
        EXECUTE format('ALTER FUNCTION %s RESET search_path', f);
    END LOOP;
END
$$;
"""

# as the migrating account: the users' tables and the learner's settings are not roar_owner's
DOWNGRADE_GRANTS = """
DO $$
DECLARE
    w roar.watched_table;
BEGIN
    FOR w IN SELECT * FROM roar.watched_table LOOP
        EXECUTE format('GRANT SELECT, UPDATE ON %s TO roar_learner', w.relation);
        EXECUTE format('REVOKE SELECT, UPDATE ON %s FROM roar_filler', w.relation);
    END LOOP;
    EXECUTE format('ALTER ROLE roar_learner IN DATABASE %I RESET search_path', current_database());
    EXECUTE format('ALTER ROLE roar_learner IN DATABASE %I RESET lock_timeout', current_database());
END
$$;
"""

DOWNGRADE_FILLER = """
DROP FUNCTION roar.read_watched(regclass);
DROP FUNCTION roar.fill_watched(regclass, jsonb);
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def upgrade() -> None:
    _execute(ROLES)
    _as("roar_owner", FILLER_RIGHTS)
    _as("roar_filler", FILLER_FUNCTIONS)
    _as("roar_owner", "REVOKE CREATE ON SCHEMA roar FROM roar_filler;" + WATCH + RULES + REGISTRY_GUARD + SEARCH_PATHS)
    _execute(REGRANT)  # on the users' own tables: only their owner or a superuser may grant
    _execute("REVOKE roar_filler FROM CURRENT_USER;")


def downgrade() -> None:
    _execute("GRANT roar_filler TO CURRENT_USER;")
    _as("roar_filler", DOWNGRADE_FILLER)
    _as("roar_owner", DOWNGRADE)
    _execute(DOWNGRADE_GRANTS)
    _as("roar_owner", "REVOKE SELECT ON roar.watched_table, roar.cell_prediction FROM roar_filler;"
                      "REVOKE USAGE ON SCHEMA roar FROM roar_filler;")  # fmt: skip
    _execute("REVOKE roar_filler FROM CURRENT_USER;")
