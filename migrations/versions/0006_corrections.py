"""Corrections and confirmations of predictions, one provenance rule for every knowledge table.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15

A client (anyone but ``roar_learner``) who updates a predicted row either
corrects it (changes its value) or confirms it (sets a source other than
``predicted``). Either way the row becomes an observation: its source is the
one given (``observed`` when the statement left it at ``predicted``), its
``model_run`` is cleared, and its confidence is the one the statement gave,
or 1 (certain) when it left the prediction's confidence as it was. Before,
the obvious correction ``SET relation = false, confidence = 0.99, source =
'observed'`` was refused because the old ``model_run`` was carried into the
new row, and ``SET relation = false`` kept the prediction's confidence, so a
correction at confidence 0.5 still read as true.

An update of a predicted row that changes neither value nor source (``SET
confidence = confidence``, ``SET model_run = 1``) is refused with a message
that says how to correct or confirm: silently turning guesses into facts, or
silently ignoring a statement that looks like a confirmation, would both
mislead.

A client's DELETE of a predicted row is recorded in the outbox like any
other change, so the next refit predicts the cell again; only the learner's
own writes stay out of the outbox.

``roar.affordance`` breaks a tie (observations averaging exactly 0.5) by the
newest observation instead of calling it true. The bulk path (the merge
functions behind ``roar import``, the REST API and the simulator) no longer
lets a NULL request erase a stored value of the same cell and source:
importing "please fill this cell" over an existing observation had silently
wiped it (the demo's NULL request for spoon/cut/with erased the observation
that a spoon does not cut). ``public.object_action`` accepts UPDATE and
DELETE. Watched tables get ``roar.confirm_cell`` (a wide table has no source
column).
"""

from __future__ import annotations

from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

SOURCES = "'observed', 'mined', 'planner', 'sim', 'predicted'"

PROVENANCE = f"""
CREATE TYPE roar.provenance AS (source text, model_run bigint, confidence real);

-- The provenance rule of every knowledge table, for one row: what to store as its source, model run and
-- confidence. ``value_changed`` says whether an UPDATE changed the row's value column(s); ``cell`` names
-- the cell in messages.
CREATE FUNCTION roar.decide_provenance(
    op text, cell text, value_changed boolean,
    new_source text, new_run bigint, new_confidence real,
    old_source text, old_run bigint, old_confidence real)
RETURNS roar.provenance LANGUAGE plpgsql STABLE AS $$
BEGIN
    IF new_source IS NULL OR new_source NOT IN ({SOURCES}) THEN
        RAISE EXCEPTION 'unknown source "%" (expected observed, mined, planner, sim or predicted)',
            new_source USING ERRCODE = 'check_violation';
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
                  HINT = 'store observations with source observed, mined, planner or sim';
    END IF;
    RETURN ROW(new_source, NULL::bigint, new_confidence);
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_action_object() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    act roar.action;
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.action := roar.normalize_name(NEW.action, 'action');
    NEW.object := roar.normalize_name(NEW.object, 'object');
    IF NEW.role IS NOT NULL THEN
        NEW.role := roar.normalize_name(NEW.role, 'role');
    END IF;
    act := roar.known_action(NEW.action);
    IF NEW.role IS NOT NULL AND NOT NEW.role = ANY (act.roles) THEN
        RAISE EXCEPTION 'action "%" has no role "%" (declared roles: %)',
            NEW.action, NEW.role, coalesce(nullif(array_to_string(act.roles, ', '), ''), 'none')
            USING ERRCODE = 'check_violation';
    END IF;
    PERFORM roar.check_confidence(NEW.confidence);
    decided := roar.decide_provenance(
        TG_OP, format('%s/%s/%s', NEW.action, coalesce(NEW.role, '-'), NEW.object),
        CASE WHEN updating THEN NEW.relation IS DISTINCT FROM OLD.relation END,
        NEW.source, NEW.model_run, NEW.confidence,
        CASE WHEN updating THEN OLD.source END, CASE WHEN updating THEN OLD.model_run END,
        CASE WHEN updating THEN OLD.confidence END);
    NEW.source := decided.source;
    NEW.model_run := decided.model_run;
    NEW.confidence := decided.confidence;
    PERFORM roar.ensure_object(NEW.object);
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_object_feature() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    declared text;
    wanted text := CASE WHEN NEW.value IS NOT NULL THEN 'numeric' ELSE 'boolean' END;
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.object := roar.normalize_name(NEW.object, 'object');
    NEW.feature := roar.normalize_name(NEW.feature, 'feature');
    PERFORM roar.check_confidence(NEW.confidence);
    IF NEW.value IS NOT NULL AND NEW.value IN ('NaN', 'Infinity', '-Infinity') THEN
        RAISE EXCEPTION 'feature value must be a finite number, got %', NEW.value
            USING ERRCODE = 'check_violation';
    END IF;
    SELECT kind INTO declared FROM roar.feature WHERE name = NEW.feature;
    IF declared IS NULL THEN
        INSERT INTO roar.feature (name, kind) VALUES (NEW.feature, wanted) ON CONFLICT (name) DO NOTHING;
    ELSIF (NEW.value IS NOT NULL AND declared = 'boolean') OR (NEW.relation IS NOT NULL AND declared = 'numeric') THEN
        RAISE EXCEPTION 'feature "%" is %, set % instead', NEW.feature, declared,
            CASE declared WHEN 'boolean' THEN 'relation' ELSE 'value' END
            USING ERRCODE = 'check_violation';
    END IF;
    decided := roar.decide_provenance(
        TG_OP, format('%s/%s', NEW.object, NEW.feature),
        CASE WHEN updating THEN (NEW.relation, NEW.value) IS DISTINCT FROM (OLD.relation, OLD.value) END,
        NEW.source, NEW.model_run, NEW.confidence,
        CASE WHEN updating THEN OLD.source END, CASE WHEN updating THEN OLD.model_run END,
        CASE WHEN updating THEN OLD.confidence END);
    NEW.source := decided.source;
    NEW.model_run := decided.model_run;
    NEW.confidence := decided.confidence;
    PERFORM roar.ensure_object(NEW.object);
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_interaction() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    act roar.action;
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.action := roar.normalize_name(NEW.action, 'action');
    NEW.object := roar.normalize_name(NEW.object, 'object');
    IF NEW.other_object IS NOT NULL THEN
        NEW.other_object := roar.normalize_name(NEW.other_object, 'other_object');
    END IF;
    IF NEW.effect IS NOT NULL THEN
        NEW.effect := roar.normalize_name(NEW.effect, 'effect');
    END IF;
    act := roar.known_action(NEW.action);
    IF act.arity = 2 AND NEW.other_object IS NULL THEN
        RAISE EXCEPTION 'action "%" acts on a pair: other_object is required', NEW.action
            USING ERRCODE = 'check_violation';
    ELSIF act.arity = 1 AND NEW.other_object IS NOT NULL THEN
        RAISE EXCEPTION 'action "%" acts on one object: other_object must be NULL', NEW.action
            USING ERRCODE = 'check_violation';
    END IF;
    IF NEW.effect IS NOT NULL AND NOT NEW.effect = ANY (act.effects) THEN
        RAISE EXCEPTION 'effect "%" is not declared for action "%" (declared: %)',
            NEW.effect, NEW.action, coalesce(nullif(array_to_string(act.effects, ', '), ''), 'none')
            USING ERRCODE = 'check_violation';
    END IF;
    PERFORM roar.check_confidence(NEW.confidence);
    decided := roar.decide_provenance(
        TG_OP, format('%s/%s/%s', NEW.action, NEW.object, coalesce(NEW.other_object, '-')),
        CASE WHEN updating THEN NEW.effect IS DISTINCT FROM OLD.effect END,
        NEW.source, NEW.model_run, NEW.confidence,
        CASE WHEN updating THEN OLD.source END, CASE WHEN updating THEN OLD.model_run END,
        CASE WHEN updating THEN OLD.confidence END);
    NEW.source := decided.source;
    NEW.model_run := decided.model_run;
    NEW.confidence := decided.confidence;
    PERFORM roar.ensure_object(NEW.object);
    IF NEW.other_object IS NOT NULL THEN
        PERFORM roar.ensure_object(NEW.other_object);
    END IF;
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

DROP FUNCTION roar.guard_provenance(text, text, bigint, text);
"""

# 0004's, but a deleted prediction is news (the cell is to be predicted again), and a row deleted from a
# watched table takes the provenance of its predicted cells with it: a new row with the same key is the
# user's, even where its value equals what ROAR had written.
RECORD_CHANGE = """
CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    qualified text := quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME);
    keys text := (SELECT string_agg(format('%L, r.%I', k, k), ', ') FROM unnest(TG_ARGV[1:]) AS k);
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted' AND TG_OP <> 'DELETE'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
    EXECUTE format(
        'INSERT INTO roar.change (table_name, op, keys) '
        'SELECT %L, %L, jsonb_build_object(%s) FROM changed_rows AS r %s',
        qualified, TG_OP, keys, row_filter);
    GET DIAGNOSTICS recorded = ROW_COUNT;
    IF TG_OP = 'DELETE' AND TG_ARGV[0] = 'all' THEN
        EXECUTE format(
            'DELETE FROM roar.cell_prediction WHERE table_name = %L '
            'AND row_key IN (SELECT jsonb_build_object(%s) FROM changed_rows AS r)', qualified, keys);
    END IF;
    IF recorded > 0 THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;
"""

AFFORDANCE_VIEW = """
CREATE OR REPLACE VIEW roar.affordance AS
WITH cell AS (
    SELECT action, role, object,
           avg(CASE WHEN relation THEN coalesce(confidence, 1) ELSE 1 - coalesce(confidence, 1) END)
               FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS observed_p_true,
           count(*) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS n_observations,
           array_agg(DISTINCT source) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL)
               AS observed_sources,
           (array_agg(relation ORDER BY updated_at DESC, id DESC)
               FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL))[1] AS newest_observation,
           bool_or(relation) FILTER (WHERE source = 'predicted') AS predicted_relation,
           max(confidence) FILTER (WHERE source = 'predicted') AS predicted_confidence,
           max(model_run) FILTER (WHERE source = 'predicted') AS predicted_run,
           max(updated_at) AS updated_at
    FROM roar.action_object
    GROUP BY action, role, object
)
SELECT action, role, object,
       CASE WHEN observed_p_true > 0.5 THEN true
            WHEN observed_p_true < 0.5 THEN false
            WHEN observed_p_true IS NOT NULL THEN newest_observation
            ELSE predicted_relation END AS relation,
       (CASE WHEN observed_p_true IS NOT NULL THEN greatest(observed_p_true, 1 - observed_p_true)
             ELSE predicted_confidence END)::real AS confidence,
       (CASE WHEN observed_p_true IS NOT NULL THEN observed_p_true
             WHEN predicted_relation THEN predicted_confidence
             ELSE 1 - predicted_confidence END)::real AS p_true,
       CASE WHEN observed_p_true IS NOT NULL THEN 'observed'
            WHEN predicted_relation IS NOT NULL THEN 'predicted'
            ELSE 'missing' END AS provenance,
       CASE WHEN observed_p_true IS NULL THEN
                CASE WHEN predicted_relation IS NOT NULL THEN 'predicted' END
            WHEN cardinality(observed_sources) = 1 THEN observed_sources[1]
            ELSE 'mixed' END AS source,
       CASE WHEN observed_p_true IS NULL THEN predicted_run END AS model_run,
       n_observations,
       updated_at
FROM cell;
"""

OBJECT_ACTION = """
-- The seed report's table shape accepts the statements its users will write: UPDATE a score (an
-- observation of that score, under the same rule as roar.action_object) and DELETE a cell.
CREATE FUNCTION roar.object_action_update() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    shown text;
BEGIN
    IF (NEW.object, NEW.action, NEW.preposition) IS DISTINCT FROM (OLD.object, OLD.action, OLD.preposition) THEN
        RAISE EXCEPTION 'object_action: only score can be updated; to move a fact, DELETE it and INSERT the new one'
            USING ERRCODE = 'feature_not_supported';
    END IF;
    IF NEW.score IS NOT DISTINCT FROM OLD.score THEN
        SELECT provenance INTO shown FROM roar.affordance
        WHERE action = OLD.action AND role IS NOT DISTINCT FROM OLD.preposition AND object = OLD.object;
        IF shown = 'predicted' THEN
            RAISE EXCEPTION 'this UPDATE leaves the predicted score of %/%/% as it is',
                OLD.action, coalesce(OLD.preposition, '-'), OLD.object
                USING ERRCODE = 'check_violation',
                      HINT = 'to correct or confirm a prediction, set its score (1 = it holds, 0 = it does not)';
        END IF;
        RETURN NEW;
    END IF;
    IF NEW.score IS NULL OR NOT (NEW.score >= 0 AND NEW.score <= 1) THEN
        RAISE EXCEPTION 'score must be a number in [0, 1], got %', coalesce(NEW.score::text, 'NULL')
            USING ERRCODE = 'check_violation';
    END IF;
    INSERT INTO roar.action_object AS existing (action, role, object, relation, confidence, source)
    VALUES (OLD.action, OLD.preposition, OLD.object,
            NEW.score >= 0.5, greatest(NEW.score, 1 - NEW.score),
            coalesce(nullif(current_setting('roar.source', true), ''), 'observed'))
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence;
    RETURN NEW;
END
$$;
CREATE TRIGGER object_action_update INSTEAD OF UPDATE ON public.object_action
    FOR EACH ROW EXECUTE FUNCTION roar.object_action_update();

CREATE FUNCTION roar.object_action_delete() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    DELETE FROM roar.action_object
    WHERE action = OLD.action AND role IS NOT DISTINCT FROM OLD.preposition AND object = OLD.object;
    RETURN OLD;
END
$$;
CREATE TRIGGER object_action_delete INSTEAD OF DELETE ON public.object_action
    FOR EACH ROW EXECUTE FUNCTION roar.object_action_delete();
GRANT UPDATE, DELETE ON public.object_action TO roar_client;
"""

CONFIRM_CELL = """
-- A wide table has no source column: confirming a predicted cell means forgetting that ROAR wrote it.
CREATE FUNCTION roar.confirm_cell(target regclass, row_key jsonb, column_name text) RETURNS boolean
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    name text;
    forgotten bigint;
BEGIN
    SELECT w.table_name INTO name FROM roar.watched_table w WHERE w.relation = target;
    IF name IS NULL THEN
        RAISE EXCEPTION '% is not watched', target USING ERRCODE = 'invalid_parameter_value';
    END IF;
    IF NOT has_table_privilege(session_user, target, 'UPDATE') THEN
        RAISE EXCEPTION 'confirming a cell of % needs UPDATE on it', target USING ERRCODE = 'insufficient_privilege';
    END IF;
    DELETE FROM roar.cell_prediction p
    WHERE p.table_name = name AND p.row_key = confirm_cell.row_key AND p.column_name = confirm_cell.column_name;
    GET DIAGNOSTICS forgotten = ROW_COUNT;
    IF forgotten > 0 THEN
        INSERT INTO roar.change (table_name, op, keys) VALUES (name, 'UPDATE', confirm_cell.row_key);
        PERFORM pg_notify('roar_change', name);
    END IF;
    RETURN forgotten > 0;
END
$$;
COMMENT ON FUNCTION roar.confirm_cell(regclass, jsonb, text) IS
    'Confirm a predicted cell of a watched table: it counts as an observation from now on (false: not predicted).';
GRANT EXECUTE ON FUNCTION roar.confirm_cell(regclass, jsonb, text) TO roar_client;
"""


KEEP_ON_REQUEST = """
-- A batch row without a value is a request ("fill this cell"): it never erases the value stored for the
-- same (cell, source). Only the merge functions run as roar_bulk_writer; a client's explicit
-- UPDATE ... SET relation = NULL still asks for the cell to be predicted again.
CREATE FUNCTION roar.skip_row() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    RETURN NULL;
END
$$;
CREATE TRIGGER action_object_keep_on_request BEFORE UPDATE ON roar.action_object FOR EACH ROW
    WHEN (current_user = 'roar_bulk_writer' AND NEW.relation IS NULL AND OLD.relation IS NOT NULL)
    EXECUTE FUNCTION roar.skip_row();
CREATE TRIGGER object_feature_keep_on_request BEFORE UPDATE ON roar.object_feature FOR EACH ROW
    WHEN (current_user = 'roar_bulk_writer' AND NEW.relation IS NULL AND NEW.value IS NULL
          AND (OLD.relation IS NOT NULL OR OLD.value IS NOT NULL))
    EXECUTE FUNCTION roar.skip_row();
CREATE TRIGGER interaction_keep_on_request BEFORE UPDATE ON roar.interaction FOR EACH ROW
    WHEN (current_user = 'roar_bulk_writer' AND NEW.effect IS NULL AND OLD.effect IS NOT NULL)
    EXECUTE FUNCTION roar.skip_row();
"""

DOWNGRADE = f"""
DROP TRIGGER action_object_keep_on_request ON roar.action_object;
DROP TRIGGER object_feature_keep_on_request ON roar.object_feature;
DROP TRIGGER interaction_keep_on_request ON roar.interaction;
DROP FUNCTION roar.skip_row();
DROP FUNCTION roar.confirm_cell(regclass, jsonb, text);
REVOKE UPDATE, DELETE ON public.object_action FROM roar_client;
DROP TRIGGER object_action_delete ON public.object_action;
DROP TRIGGER object_action_update ON public.object_action;
DROP FUNCTION roar.object_action_delete();
DROP FUNCTION roar.object_action_update();
-- 0001's provenance rule and validation triggers, 0001's view, 0004's outbox function
CREATE FUNCTION roar.guard_provenance(op text, new_source text, new_run bigint, old_source text)
RETURNS text LANGUAGE plpgsql STABLE AS $$
DECLARE
    is_learner boolean := pg_has_role(current_user, 'roar_learner', 'MEMBER');
BEGIN
    IF new_source IS NULL OR new_source NOT IN ({SOURCES}) THEN
        RAISE EXCEPTION 'unknown source "%" (expected observed, mined, planner, sim or predicted)',
            new_source USING ERRCODE = 'check_violation';
    END IF;
    IF is_learner THEN
        RETURN new_source;
    END IF;
    IF op = 'UPDATE' AND old_source = 'predicted' AND new_source = 'predicted' THEN
        -- a client wrote to a predicted cell: it becomes an observation (the
        -- caller clears model_run for every non-predicted row)
        RETURN 'observed';
    END IF;
    IF new_source = 'predicted' OR new_run IS NOT NULL THEN
        RAISE EXCEPTION 'only roar_learner may write predictions (source = ''predicted'' or model_run)'
            USING ERRCODE = 'insufficient_privilege',
                  HINT = 'store observations with source observed, mined, planner or sim';
    END IF;
    RETURN new_source;
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_action_object() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    act roar.action;
BEGIN
    NEW.action := roar.normalize_name(NEW.action, 'action');
    NEW.object := roar.normalize_name(NEW.object, 'object');
    IF NEW.role IS NOT NULL THEN
        NEW.role := roar.normalize_name(NEW.role, 'role');
    END IF;
    act := roar.known_action(NEW.action);
    IF NEW.role IS NOT NULL AND NOT NEW.role = ANY (act.roles) THEN
        RAISE EXCEPTION 'action "%" has no role "%" (declared roles: %)',
            NEW.action, NEW.role, coalesce(nullif(array_to_string(act.roles, ', '), ''), 'none')
            USING ERRCODE = 'check_violation';
    END IF;
    PERFORM roar.check_confidence(NEW.confidence);
    NEW.source := roar.guard_provenance(TG_OP, NEW.source, NEW.model_run,
                                        CASE WHEN TG_OP = 'UPDATE' THEN OLD.source END);
    IF NEW.source <> 'predicted' THEN
        NEW.model_run := NULL;
    END IF;
    PERFORM roar.ensure_object(NEW.object);
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_object_feature() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    declared text;
    wanted text := CASE WHEN NEW.value IS NOT NULL THEN 'numeric' ELSE 'boolean' END;
BEGIN
    NEW.object := roar.normalize_name(NEW.object, 'object');
    NEW.feature := roar.normalize_name(NEW.feature, 'feature');
    PERFORM roar.check_confidence(NEW.confidence);
    IF NEW.value IS NOT NULL AND NEW.value IN ('NaN', 'Infinity', '-Infinity') THEN
        RAISE EXCEPTION 'feature value must be a finite number, got %', NEW.value
            USING ERRCODE = 'check_violation';
    END IF;
    SELECT kind INTO declared FROM roar.feature WHERE name = NEW.feature;
    IF declared IS NULL THEN
        INSERT INTO roar.feature (name, kind) VALUES (NEW.feature, wanted) ON CONFLICT (name) DO NOTHING;
    ELSIF (NEW.value IS NOT NULL AND declared = 'boolean') OR (NEW.relation IS NOT NULL AND declared = 'numeric') THEN
        RAISE EXCEPTION 'feature "%" is %, set % instead', NEW.feature, declared,
            CASE declared WHEN 'boolean' THEN 'relation' ELSE 'value' END
            USING ERRCODE = 'check_violation';
    END IF;
    NEW.source := roar.guard_provenance(TG_OP, NEW.source, NEW.model_run,
                                        CASE WHEN TG_OP = 'UPDATE' THEN OLD.source END);
    IF NEW.source <> 'predicted' THEN
        NEW.model_run := NULL;
    END IF;
    PERFORM roar.ensure_object(NEW.object);
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.validate_interaction() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    act roar.action;
BEGIN
    NEW.action := roar.normalize_name(NEW.action, 'action');
    NEW.object := roar.normalize_name(NEW.object, 'object');
    IF NEW.other_object IS NOT NULL THEN
        NEW.other_object := roar.normalize_name(NEW.other_object, 'other_object');
    END IF;
    IF NEW.effect IS NOT NULL THEN
        NEW.effect := roar.normalize_name(NEW.effect, 'effect');
    END IF;
    act := roar.known_action(NEW.action);
    IF act.arity = 2 AND NEW.other_object IS NULL THEN
        RAISE EXCEPTION 'action "%" acts on a pair: other_object is required', NEW.action
            USING ERRCODE = 'check_violation';
    ELSIF act.arity = 1 AND NEW.other_object IS NOT NULL THEN
        RAISE EXCEPTION 'action "%" acts on one object: other_object must be NULL', NEW.action
            USING ERRCODE = 'check_violation';
    END IF;
    IF NEW.effect IS NOT NULL AND NOT NEW.effect = ANY (act.effects) THEN
        RAISE EXCEPTION 'effect "%" is not declared for action "%" (declared: %)',
            NEW.effect, NEW.action, coalesce(nullif(array_to_string(act.effects, ', '), ''), 'none')
            USING ERRCODE = 'check_violation';
    END IF;
    PERFORM roar.check_confidence(NEW.confidence);
    NEW.source := roar.guard_provenance(TG_OP, NEW.source, NEW.model_run,
                                        CASE WHEN TG_OP = 'UPDATE' THEN OLD.source END);
    IF NEW.source <> 'predicted' THEN
        NEW.model_run := NULL;
    END IF;
    PERFORM roar.ensure_object(NEW.object);
    IF NEW.other_object IS NOT NULL THEN
        PERFORM roar.ensure_object(NEW.other_object);
    END IF;
    NEW.updated_at := now();
    RETURN NEW;
END
$$;

CREATE OR REPLACE VIEW roar.affordance AS
WITH cell AS (
    SELECT action, role, object,
           avg(CASE WHEN relation THEN coalesce(confidence, 1) ELSE 1 - coalesce(confidence, 1) END)
               FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS observed_p_true,
           count(*) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS n_observations,
           array_agg(DISTINCT source) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL)
               AS observed_sources,
           bool_or(relation) FILTER (WHERE source = 'predicted') AS predicted_relation,
           max(confidence) FILTER (WHERE source = 'predicted') AS predicted_confidence,
           max(model_run) FILTER (WHERE source = 'predicted') AS predicted_run,
           max(updated_at) AS updated_at
    FROM roar.action_object
    GROUP BY action, role, object
)
SELECT action, role, object,
       CASE WHEN observed_p_true IS NOT NULL THEN observed_p_true >= 0.5
            ELSE predicted_relation END AS relation,
       (CASE WHEN observed_p_true IS NOT NULL THEN greatest(observed_p_true, 1 - observed_p_true)
             ELSE predicted_confidence END)::real AS confidence,
       (CASE WHEN observed_p_true IS NOT NULL THEN observed_p_true
             WHEN predicted_relation THEN predicted_confidence
             ELSE 1 - predicted_confidence END)::real AS p_true,
       CASE WHEN observed_p_true IS NOT NULL THEN 'observed'
            WHEN predicted_relation IS NOT NULL THEN 'predicted'
            ELSE 'missing' END AS provenance,
       CASE WHEN observed_p_true IS NULL THEN
                CASE WHEN predicted_relation IS NOT NULL THEN 'predicted' END
            WHEN cardinality(observed_sources) = 1 THEN observed_sources[1]
            ELSE 'mixed' END AS source,
       CASE WHEN observed_p_true IS NULL THEN predicted_run END AS model_run,
       n_observations,
       updated_at
FROM cell;

CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    qualified text := quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME);
    keys text := (SELECT string_agg(format('%L, r.%I', k, k), ', ') FROM unnest(TG_ARGV[1:]) AS k);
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
        'SELECT %L, %L, jsonb_build_object(%s) FROM changed_rows AS r %s',
        qualified, TG_OP, keys, row_filter);
    GET DIAGNOSTICS recorded = ROW_COUNT;
    IF recorded > 0 THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;
DROP FUNCTION roar.decide_provenance(text, text, boolean, text, bigint, real, text, bigint, real);
DROP TYPE roar.provenance;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner;" + PROVENANCE + RECORD_CHANGE + AFFORDANCE_VIEW + OBJECT_ACTION
             + CONFIRM_CELL + KEEP_ON_REQUEST + "RESET ROLE;")  # fmt: skip


def downgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner;" + DOWNGRADE + "RESET ROLE;")
