"""The learning loop: refit claims, processed outbox entries, freshness, suggestions, watched tables.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13

* ``roar.change.processed_run`` marks the outbox entries a finished run
  covered; the worker marks exactly the entries visible in its snapshot
  (``pg_visible_in_snapshot``), so an entry committed late with a smaller id
  is never skipped.
* ``roar.refit_job`` is one row per watched table, claimed with
  ``FOR UPDATE SKIP LOCKED`` and kept alive by a heartbeat.
* ``roar.freshness`` tells per table how stale the predictions are.
* ``roar.suggestion`` lists the untried cells the latest run is least sure about.
* ``roar.watch(table)`` makes any user table intelligent; per-cell provenance
  of its predicted cells lives in ``roar.cell_prediction``.
"""

from __future__ import annotations

from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

UPGRADE = """
SET LOCAL ROLE roar_owner;

-- The learner's own writes are never news: without this, filling a watched
-- table (or merging NULL request rows) would wake the learner again.
CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    qualified text := quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME);
    key_columns text[] := TG_ARGV[1:];
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
    EXECUTE format(
        'INSERT INTO roar.change (table_name, op, keys) '
        'SELECT %L, %L, (SELECT jsonb_object_agg(k, to_jsonb(r) -> k) FROM unnest(%L::text[]) AS k) '
        'FROM changed_rows AS r %s',
        qualified, TG_OP, key_columns, row_filter);
    GET DIAGNOSTICS recorded = ROW_COUNT;
    IF recorded > 0 THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;

ALTER TABLE roar.change ADD COLUMN processed_run bigint REFERENCES roar.model_run (id);
CREATE INDEX change_pending ON roar.change (table_name) WHERE processed_run IS NULL;

CREATE TABLE roar.refit_job (
    table_name   text PRIMARY KEY,
    kind         text NOT NULL CONSTRAINT refit_job_kind_known
                 CHECK (kind IN ('action_object', 'object_feature', 'interaction', 'watched')),
    worker       text,
    claimed_at   timestamptz,
    heartbeat_at timestamptz,
    last_run     bigint REFERENCES roar.model_run (id)
);
COMMENT ON TABLE roar.refit_job IS
    'One row per table the learner keeps filled; a worker claims it (FOR UPDATE SKIP LOCKED) '
    'and keeps the claim alive with heartbeat_at; a claim whose heartbeat is stale is taken over.';
INSERT INTO roar.refit_job (table_name, kind) VALUES
    ('roar.action_object', 'action_object'),
    ('roar.object_feature', 'object_feature'),
    ('roar.interaction', 'interaction');

CREATE TABLE roar.watched_table (
    table_name    text PRIMARY KEY,
    relation      regclass NOT NULL UNIQUE,
    key_columns   text[] NOT NULL,
    value_columns text[] NOT NULL,
    created_at    timestamptz NOT NULL DEFAULT now()
);

-- per-cell provenance of the predictions written into watched tables
CREATE TABLE roar.cell_prediction (
    table_name  text NOT NULL REFERENCES roar.watched_table (table_name) ON DELETE CASCADE,
    row_key     jsonb NOT NULL,
    column_name text NOT NULL,
    value       jsonb NOT NULL,
    confidence  real NOT NULL CONSTRAINT cell_prediction_confidence_in_unit_interval
                CHECK (confidence >= 0 AND confidence <= 1),
    model_run   bigint NOT NULL REFERENCES roar.model_run (id),
    written_at  timestamptz NOT NULL DEFAULT now(),
    PRIMARY KEY (table_name, row_key, column_name)
);
COMMENT ON TABLE roar.cell_prediction IS
    'Which cells of a watched table hold a prediction: the value written, its confidence and run. '
    'A cell whose current value differs from the one written has been overwritten by a client '
    'and counts as an observation.';

CREATE TABLE roar.suggestion_entry (
    table_name  text NOT NULL,
    model_run   bigint NOT NULL REFERENCES roar.model_run (id) ON DELETE CASCADE,
    rank        integer NOT NULL,
    cell        jsonb NOT NULL,
    predicted   jsonb,
    confidence  real NOT NULL,
    PRIMARY KEY (model_run, rank)
);

CREATE VIEW roar.suggestion AS
SELECT s.table_name, s.rank, s.cell, s.predicted, s.confidence, s.model_run, r.finished_at
FROM roar.suggestion_entry s
JOIN roar.refit_job j ON j.table_name = s.table_name AND j.last_run = s.model_run
JOIN roar.model_run r ON r.id = s.model_run;
COMMENT ON VIEW roar.suggestion IS
    'Untried cells the latest finished run is least sure about (active learning), best first.';

CREATE VIEW roar.freshness AS
SELECT j.table_name,
       (SELECT count(*) FROM roar.change c WHERE c.table_name = j.table_name AND c.processed_run IS NULL)
           AS pending_changes,
       (SELECT min(c.created_at) FROM roar.change c
         WHERE c.table_name = j.table_name AND c.processed_run IS NULL) AS oldest_pending,
       j.last_run,
       r.learner AS last_learner,
       r.finished_at AS last_finished_at,
       j.worker AS claimed_by,
       j.heartbeat_at
FROM roar.refit_job j
LEFT JOIN roar.model_run r ON r.id = j.last_run;
COMMENT ON VIEW roar.freshness IS
    'Per table: observations committed since the last finished run (pending_changes) and that run.';

CREATE VIEW roar.predicted_cell AS
SELECT p.table_name, p.row_key, p.column_name, p.value, p.confidence, p.model_run, p.written_at
FROM roar.cell_prediction p;
COMMENT ON VIEW roar.predicted_cell IS 'Predicted cells of watched tables with their confidence and model run.';

-- registers a watched table; SECURITY DEFINER so that clients need no rights on the registry,
-- but only for tables the caller owns
CREATE FUNCTION roar.register_watch(target regclass, keys text[], vals text[]) RETURNS void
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

CREATE FUNCTION roar.unregister_watch(target regclass) RETURNS void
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

-- roar.watch: attach ROAR to a user's table so that its NULL cells get filled
CREATE FUNCTION roar.watch(target regclass, key_columns text[] DEFAULT NULL, value_columns text[] DEFAULT NULL)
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
COMMENT ON FUNCTION roar.watch(regclass, text[], text[]) IS
    'Make a table intelligent: its NULL value cells are filled by the learner (keys default to the primary key).';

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
COMMENT ON FUNCTION roar.unwatch(regclass) IS 'Remove everything roar.watch added to a table.';

GRANT SELECT ON roar.refit_job, roar.watched_table, roar.cell_prediction, roar.suggestion_entry,
    roar.suggestion, roar.freshness, roar.predicted_cell TO roar_client, roar_learner;
GRANT UPDATE ON roar.refit_job TO roar_learner;
GRANT UPDATE (processed_run), DELETE ON roar.change TO roar_learner;
GRANT INSERT, UPDATE, DELETE ON roar.cell_prediction, roar.suggestion_entry TO roar_learner;
GRANT EXECUTE ON FUNCTION roar.watch(regclass, text[], text[]), roar.unwatch(regclass) TO roar_client;

RESET ROLE;
"""

DOWNGRADE = """
SET LOCAL ROLE roar_owner;
DROP FUNCTION roar.unwatch(regclass);
DROP FUNCTION roar.watch(regclass, text[], text[]);
DROP FUNCTION roar.unregister_watch(regclass);
DROP FUNCTION roar.register_watch(regclass, text[], text[]);
DROP VIEW roar.predicted_cell, roar.freshness, roar.suggestion;
DROP TABLE roar.suggestion_entry, roar.cell_prediction, roar.watched_table, roar.refit_job;
ALTER TABLE roar.change DROP COLUMN processed_run;
RESET ROLE;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
