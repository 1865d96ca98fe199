"""Each data rule defined once, in the database, and used by every path that writes.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-15

Before, each rule was written four times: in the row triggers (0001), the
batch merge functions (0004), the importer's Python-built validation SQL and
the REST API's schemas; the list of sources alone was spelled out in five
places, and they had drifted (a blank role was an error in one path and
NULL in another; the importer accepted "yes" but not "tru").

* **Vocabulary and ranges** are functions: ``roar.sources()``,
  ``roar.observation_sources()``, ``roar.confidence_range()`` with
  ``roar.valid_confidence(x)``, ``roar.finite(x)``, and ``roar.clean_name(x)``
  for names. The tables' CHECK constraints call them, the row triggers call
  them, and ``roar/vocabulary.py`` (generated from them, checked by a test)
  gives the REST API's schemas the same lists and bounds.
* **Relational rules** -- a name is given, the action is registered, the role
  and the effect are declared, a pair action has a second object, a feature
  keeps its kind, a batch names each cell once -- are one set-returning
  function per knowledge table: ``roar.action_object_problems``,
  ``roar.object_feature_problems``, ``roar.interaction_problems``. They take
  the rows as arrays and return every problem as (row number, code,
  arguments). The row triggers call them with one row, the merge functions
  with the batch (and refuse it on the first problem), and the importer's and
  the API's diagnoses with the batch to list every problem.
* **Wording** is one function, ``roar.problem_message(code, args, style)``:
  the row triggers quote the way psql users have seen since 0001 ("cut"),
  batches quote as SQL does ('cut'), files say "action is empty" and count
  lines. ``roar.raise_problem`` raises one with its SQLSTATE and hint.
"""

from __future__ import annotations

from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

VOCABULARY = """
CREATE FUNCTION roar.sources() RETURNS text[] LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT '{observed,mined,planner,sim,predicted}'::text[]
$$;
COMMENT ON FUNCTION roar.sources() IS 'Every provenance a knowledge row may have; predicted is the learner''s.';

CREATE FUNCTION roar.observation_sources() RETURNS text[] LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT array_remove(roar.sources(), 'predicted')
$$;
COMMENT ON FUNCTION roar.observation_sources() IS 'The sources of observations: anything but the learner''s.';

CREATE FUNCTION roar.confidence_range() RETURNS numrange LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT '[0, 1]'::numrange
$$;

CREATE FUNCTION roar.valid_confidence(confidence double precision) RETURNS boolean
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT confidence IS NULL OR (confidence::numeric <@ roar.confidence_range())  -- 'NaN' is in no range
$$;

CREATE FUNCTION roar.finite(value double precision) RETURNS boolean LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT value IS NULL OR value NOT IN ('NaN', 'Infinity', '-Infinity')
$$;

-- the one wording of every problem; style: 'row' (a statement on a table), 'batch' (a merge call), 'file'
CREATE FUNCTION roar.problem_message(code text, args text[], style text DEFAULT 'batch') RETURNS text
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT CASE code
        WHEN 'empty' THEN CASE WHEN style = 'file' THEN format('%s is empty', args[1])
                               ELSE format('%s name must be non-empty', args[1]) END
        WHEN 'unknown_action' THEN format('unknown action %s', q[1])
        WHEN 'undeclared_role' THEN format('action %s has no role %s (declared: %s)', q[1], q[2],
                                           coalesce(nullif(args[3], ''), 'none'))
        WHEN 'pair_needs_other' THEN format('action %s acts on a pair: other_object is required', q[1])
        WHEN 'single_no_other' THEN format('action %s acts on one object: other_object must be NULL (empty)', q[1])
        WHEN 'undeclared_effect' THEN format('effect %s is not declared for action %s (declared: %s)', q[1], q[2],
                                             coalesce(nullif(args[3], ''), 'none'))
        WHEN 'feature_kind' THEN format('feature %s is %s, set %s instead', q[1], args[2],
                                        CASE args[2] WHEN 'boolean' THEN 'relation' ELSE 'value' END)
        WHEN 'feature_mixed' THEN format('feature %s is given both values and relations', q[1])
        WHEN 'relation_and_value' THEN 'give either relation (boolean feature) or value (numeric feature), not both'
        WHEN 'duplicate' THEN format('same cell as %s %s', CASE style WHEN 'file' THEN 'line' ELSE 'row' END, args[1])
        WHEN 'unknown_source' THEN format('unknown source %s (expected %s)', q[1],
                                          array_to_string(roar.sources(), ', '))
        WHEN 'not_observation' THEN format('source %s: a batch holds observations (%s); only roar_learner writes '
                                           'predictions', q[1], array_to_string(roar.observation_sources(), ', '))
        WHEN 'not_confidence' THEN format('%s must be a number in [%s, %s], got %s', args[1],
                                          lower(roar.confidence_range()), upper(roar.confidence_range()), q[2])
        WHEN 'not_boolean' THEN format('%s must be true or false, got %s', args[1], q[2])
        WHEN 'not_finite' THEN format('%s must be a finite number, got %s', args[1], q[2])
        WHEN 'not_detail' THEN format('column %s must hold numbers (extra columns are numeric details), got %s',
                                      args[1], q[2])
        ELSE code || ': ' || array_to_string(args, ', ')
    END
    FROM (SELECT ARRAY(SELECT CASE WHEN style = 'row' THEN '"' || a || '"' ELSE quote_literal(a) END
                       FROM unnest(args) WITH ORDINALITY AS u(a, i) ORDER BY i) AS q) quoted
$$;

CREATE FUNCTION roar.raise_problem(code text, args text[]) RETURNS void LANGUAGE plpgsql AS $$
BEGIN
    IF code = 'unknown_action' THEN
        RAISE EXCEPTION USING MESSAGE = roar.problem_message(code, args, 'row'), ERRCODE = 'foreign_key_violation',
            HINT = 'register it first: INSERT INTO roar.action (name, arity, roles, effects) VALUES (...)';
    END IF;
    RAISE EXCEPTION USING MESSAGE = roar.problem_message(code, args, 'row'), ERRCODE = 'check_violation';
END
$$;

CREATE OR REPLACE FUNCTION roar.normalize_name(raw text, what text) RETURNS text
LANGUAGE plpgsql IMMUTABLE AS $$
DECLARE
    cleaned text := roar.clean_name(raw);
BEGIN
    IF cleaned IS NULL THEN
        PERFORM roar.raise_problem('empty', ARRAY[what]);
    END IF;
    RETURN cleaned;
END
$$;

CREATE OR REPLACE FUNCTION roar.check_confidence(confidence double precision) RETURNS void
LANGUAGE plpgsql IMMUTABLE AS $$
BEGIN
    IF NOT roar.valid_confidence(confidence) THEN
        PERFORM roar.raise_problem('not_confidence', ARRAY['confidence', confidence::text]);
    END IF;
END
$$;
"""

CONSTRAINTS = (
    "".join(
        f"""
ALTER TABLE roar.{table} DROP CONSTRAINT {table}_source_known,
    ADD CONSTRAINT {table}_source_known CHECK (source = ANY (roar.sources())),
    DROP CONSTRAINT {table}_confidence_in_unit_interval,
    ADD CONSTRAINT {table}_confidence_in_unit_interval CHECK (roar.valid_confidence(confidence));
"""
        for table in ("action_object", "object_feature", "interaction")
    )
    + "".join(
        f"""
ALTER TABLE roar.{table} DROP CONSTRAINT {table}_name_normalized,
    ADD CONSTRAINT {table}_name_normalized CHECK (name IS NOT DISTINCT FROM roar.clean_name(name));
"""
        for table in ("object", "action", "feature")
    )
    + """
ALTER TABLE roar.object_feature DROP CONSTRAINT object_feature_value_finite,
    ADD CONSTRAINT object_feature_value_finite CHECK (roar.finite(value));
ALTER TABLE roar.cell_prediction DROP CONSTRAINT cell_prediction_confidence_in_unit_interval,
    ADD CONSTRAINT cell_prediction_confidence_in_unit_interval CHECK (roar.valid_confidence(confidence));
"""
)

PROBLEMS = """
-- Each function takes the rows as arrays (names already cleaned with roar.clean_name) and returns every
-- problem: the row's position in the arrays (from 1), a code for roar.problem_message and its arguments.
CREATE FUNCTION roar.action_object_problems(actions text[], roles text[], objects text[], sources text[])
RETURNS TABLE (n bigint, code text, args text[]) LANGUAGE sql STABLE AS $$
    WITH c AS (SELECT u.*, a.name AS known, a.roles AS declared
               FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(action, role, object, source, n)
               LEFT JOIN roar.action a ON a.name = u.action)
    SELECT n, 'empty', ARRAY['action'] FROM c WHERE action IS NULL
    UNION ALL SELECT n, 'empty', ARRAY['object'] FROM c WHERE object IS NULL
    UNION ALL SELECT n, 'unknown_action', ARRAY[action] FROM c WHERE action IS NOT NULL AND known IS NULL
    UNION ALL SELECT n, 'undeclared_role', ARRAY[action, role, array_to_string(declared, ', ')] FROM c
              WHERE known IS NOT NULL AND role IS NOT NULL AND NOT role = ANY (declared)
    UNION ALL SELECT d.n, 'duplicate', ARRAY[g.first::text]  -- a hash aggregate: nothing to sort
              FROM (SELECT min(c.n) AS first, array_agg(c.n) AS ns FROM c
                    GROUP BY action, role, object, source HAVING count(*) > 1) g, unnest(g.ns) AS d(n)
              WHERE d.n <> g.first
$$;

CREATE FUNCTION roar.object_feature_problems(objects text[], features text[], relations boolean[],
                                             vals double precision[], sources text[])
RETURNS TABLE (n bigint, code text, args text[]) LANGUAGE sql STABLE AS $$
    WITH c AS (SELECT u.*, f.kind AS declared,
                      CASE WHEN u.value IS NOT NULL THEN 'numeric' WHEN u.relation IS NOT NULL THEN 'boolean' END
                          AS kind
               FROM unnest(objects, features, relations, vals, sources)
                    WITH ORDINALITY AS u(object, feature, relation, value, source, n)
               LEFT JOIN roar.feature f ON f.name = u.feature)
    SELECT n, 'empty', ARRAY['object'] FROM c WHERE object IS NULL
    UNION ALL SELECT n, 'empty', ARRAY['feature'] FROM c WHERE feature IS NULL
    UNION ALL SELECT n, 'relation_and_value', '{}' FROM c WHERE relation IS NOT NULL AND value IS NOT NULL
    UNION ALL SELECT n, 'feature_kind', ARRAY[feature, declared] FROM c
              WHERE kind IS NOT NULL AND declared IS NOT NULL AND kind <> declared
    UNION ALL SELECT min(n), 'feature_mixed', ARRAY[feature] FROM c WHERE kind IS NOT NULL
              GROUP BY feature HAVING count(DISTINCT kind) > 1
    UNION ALL SELECT d.n, 'duplicate', ARRAY[g.first::text]
              FROM (SELECT min(c.n) AS first, array_agg(c.n) AS ns FROM c
                    GROUP BY object, feature, source HAVING count(*) > 1) g, unnest(g.ns) AS d(n)
              WHERE d.n <> g.first
$$;

CREATE FUNCTION roar.interaction_problems(actions text[], objects text[], other_objects text[], effects text[],
                                          sources text[])
RETURNS TABLE (n bigint, code text, args text[]) LANGUAGE sql STABLE AS $$
    WITH c AS (SELECT u.*, a.name AS known, a.arity, a.effects AS declared
               FROM unnest(actions, objects, other_objects, effects, sources)
                    WITH ORDINALITY AS u(action, object, other_object, effect, source, n)
               LEFT JOIN roar.action a ON a.name = u.action)
    SELECT n, 'empty', ARRAY['action'] FROM c WHERE action IS NULL
    UNION ALL SELECT n, 'empty', ARRAY['object'] FROM c WHERE object IS NULL
    UNION ALL SELECT n, 'unknown_action', ARRAY[action] FROM c WHERE action IS NOT NULL AND known IS NULL
    UNION ALL SELECT n, 'pair_needs_other', ARRAY[action] FROM c WHERE arity = 2 AND other_object IS NULL
    UNION ALL SELECT n, 'single_no_other', ARRAY[action] FROM c WHERE arity = 1 AND other_object IS NOT NULL
    UNION ALL SELECT n, 'undeclared_effect', ARRAY[effect, action, array_to_string(declared, ', ')] FROM c
              WHERE known IS NOT NULL AND effect IS NOT NULL AND NOT effect = ANY (declared)
    UNION ALL SELECT d.n, 'duplicate', ARRAY[g.first::text]
              FROM (SELECT min(c.n) AS first, array_agg(c.n) AS ns FROM c
                    GROUP BY action, object, other_object, source HAVING count(*) > 1) g, unnest(g.ns) AS d(n)
              WHERE d.n <> g.first
$$;
"""

TRIGGERS = """
CREATE OR REPLACE FUNCTION roar.validate_action_object() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.action := roar.normalize_name(NEW.action, 'action');
    NEW.object := roar.normalize_name(NEW.object, 'object');
    IF NEW.role IS NOT NULL THEN
        NEW.role := roar.normalize_name(NEW.role, 'role');
    END IF;
    PERFORM roar.raise_problem(p.code, p.args)
    FROM roar.action_object_problems(ARRAY[NEW.action], ARRAY[NEW.role], ARRAY[NEW.object], ARRAY[NEW.source]) p
    LIMIT 1;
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
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.object := roar.normalize_name(NEW.object, 'object');
    NEW.feature := roar.normalize_name(NEW.feature, 'feature');
    PERFORM roar.check_confidence(NEW.confidence);
    IF NOT roar.finite(NEW.value) THEN
        PERFORM roar.raise_problem('not_finite', ARRAY['feature value', NEW.value::text]);
    END IF;
    PERFORM roar.raise_problem(p.code, p.args)
    FROM roar.object_feature_problems(ARRAY[NEW.object], ARRAY[NEW.feature], ARRAY[NEW.relation], ARRAY[NEW.value],
                                      ARRAY[NEW.source]) p
    LIMIT 1;
    INSERT INTO roar.feature (name, kind)
    VALUES (NEW.feature, CASE WHEN NEW.value IS NOT NULL THEN 'numeric' ELSE 'boolean' END)
    ON CONFLICT (name) DO NOTHING;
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
    PERFORM roar.raise_problem(p.code, p.args)
    FROM roar.interaction_problems(ARRAY[NEW.action], ARRAY[NEW.object], ARRAY[NEW.other_object], ARRAY[NEW.effect],
                                   ARRAY[NEW.source]) p
    LIMIT 1;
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

CREATE OR REPLACE FUNCTION roar.object_action_insert() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NOT roar.valid_confidence(NEW.score) THEN
        PERFORM roar.raise_problem('not_confidence', ARRAY['score', NEW.score::text]);
    END IF;
    INSERT INTO roar.action_object AS existing (action, role, object, relation, confidence, source)
    VALUES (NEW.action, NEW.preposition, NEW.object,
            NEW.score >= 0.5, greatest(NEW.score, 1 - NEW.score),
            coalesce(nullif(current_setting('roar.source', true), ''), 'observed'))
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence;
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.object_action_update() RETURNS trigger LANGUAGE plpgsql AS $$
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
    IF NEW.score IS NULL OR NOT roar.valid_confidence(NEW.score) THEN
        PERFORM roar.raise_problem('not_confidence', ARRAY['score', coalesce(NEW.score::text, 'NULL')]);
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

DROP FUNCTION roar.known_action(text);
"""

BATCH_SHAPE = """
CREATE OR REPLACE FUNCTION roar.refuse_batch(problem text, hint text DEFAULT NULL) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
    IF problem IS NOT NULL AND hint IS NOT NULL THEN
        RAISE EXCEPTION 'batch refused, nothing written: %', problem USING ERRCODE = 'check_violation', HINT = hint;
    ELSIF problem IS NOT NULL THEN
        RAISE EXCEPTION 'batch refused, nothing written: %', problem USING ERRCODE = 'check_violation';
    END IF;
END
$$;

CREATE OR REPLACE FUNCTION roar.check_batch_shape(lengths integer[], sources text[]) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
    IF EXISTS (SELECT 1 FROM unnest(lengths) AS n WHERE n IS NULL) THEN
        PERFORM roar.refuse_batch('a column array is NULL (pass an array of NULLs for a column without values)');
    END IF;
    IF (SELECT count(DISTINCT n) FROM unnest(lengths) AS n) > 1 THEN
        PERFORM roar.refuse_batch(format('the column arrays differ in length (%s)', array_to_string(lengths, ', ')));
    END IF;
    PERFORM roar.refuse_batch((
        SELECT roar.problem_message('not_observation', ARRAY[s])
        FROM unnest(sources) AS s WHERE NOT coalesce(s, 'observed') = ANY (roar.observation_sources()) LIMIT 1));
END
$$;

-- an optional name given blank: a statement on the table refuses "role = '  '", so a batch does too (the
-- merge cleans names, and a blank one would otherwise become NULL: another cell). Confidences and values stay
-- the tables' CHECK constraints, which hold for every write.
CREATE FUNCTION roar.blank_names(names text[], what text)
RETURNS TABLE (n bigint, code text, args text[]) LANGUAGE sql IMMUTABLE AS $$
    SELECT u.n, 'empty', ARRAY[what] FROM unnest(names) WITH ORDINALITY AS u(x, n)
    WHERE u.x IS NOT NULL AND roar.clean_name(u.x) IS NULL
$$;
"""

MERGES = """
CREATE OR REPLACE FUNCTION roar.merge_action_object(
    actions text[], roles text[], objects text[], relations boolean[], confidences real[], sources text[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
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
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)
              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)
    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s
    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)
    ORDER BY u.a, u.r, u.o, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = now()
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_object_feature(
    objects text[], features text[], relations boolean[], vals double precision[], confidences real[],
    sources text[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
    o text[];
    f text[];
    s text[];
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(objects), cardinality(features), cardinality(relations),
        cardinality(vals), cardinality(confidences), cardinality(sources)], sources);
    SELECT array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(roar.clean_name(u.f) ORDER BY u.n),
           array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO o, f, s
    FROM unnest(objects, features, sources) WITH ORDINALITY AS u(o, f, s, n);
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM roar.object_feature_problems(o, f, relations, vals, s) p ORDER BY p.n LIMIT 1));
    INSERT INTO roar.feature (name, kind)
    SELECT u.f, coalesce(max(CASE WHEN u.v IS NOT NULL THEN 'numeric' WHEN u.rel IS NOT NULL THEN 'boolean' END),
                         'boolean')
    FROM unnest(f, relations, vals) AS u(f, rel, v) GROUP BY u.f ON CONFLICT (name) DO NOTHING;
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
    INSERT INTO roar.object_feature AS t (object, feature, relation, value, confidence, source)
    SELECT u.o, u.f, u.rel, u.v, u.conf, u.s
    FROM unnest(o, f, relations, vals, confidences, s) WITH ORDINALITY AS u(o, f, rel, v, conf, s, n)
    ORDER BY u.o, u.f, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT object_feature_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, value = EXCLUDED.value, confidence = EXCLUDED.confidence,
                  updated_at = now()
    WHERE (t.relation, t.value, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.value, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_interaction(
    actions text[], objects text[], other_objects text[], effects text[], confidences real[], sources text[],
    measurements jsonb[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
    a text[];
    o text[];
    oo text[];
    e text[];
    s text[];
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(objects), cardinality(other_objects),
        cardinality(effects), cardinality(confidences), cardinality(sources), cardinality(measurements)], sources);
    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.o) ORDER BY u.n),
           array_agg(roar.clean_name(u.oo) ORDER BY u.n), array_agg(roar.clean_name(u.e) ORDER BY u.n),
           array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO a, o, oo, e, s
    FROM unnest(actions, objects, other_objects, effects, sources) WITH ORDINALITY AS u(a, o, oo, e, s, n);
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.interaction_problems(a, o, oo, e, s)
              UNION ALL SELECT * FROM roar.blank_names(other_objects, 'other_object')
              UNION ALL SELECT * FROM roar.blank_names(effects, 'effect')) p ORDER BY p.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT x FROM unnest(o) AS x UNION SELECT x FROM unnest(oo) AS x
                                        WHERE x IS NOT NULL));
    INSERT INTO roar.interaction AS t (action, object, other_object, effect, confidence, source, details)
    SELECT u.a, u.o, u.oo, u.e, u.conf, u.s, u.d
    FROM unnest(a, o, oo, e, confidences, s, measurements) WITH ORDINALITY AS u(a, o, oo, e, conf, s, d, n)
    ORDER BY u.a, u.o, u.oo, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT interaction_one_per_source
    DO UPDATE SET effect = EXCLUDED.effect, confidence = EXCLUDED.confidence, details = EXCLUDED.details,
                  updated_at = now()
    WHERE (t.effect, t.confidence, t.details) IS DISTINCT FROM (EXCLUDED.effect, EXCLUDED.confidence, EXCLUDED.details);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;
"""

GRANTS = """
GRANT EXECUTE ON FUNCTION roar.action_object_problems(text[], text[], text[], text[]),
    roar.object_feature_problems(text[], text[], boolean[], double precision[], text[]),
    roar.interaction_problems(text[], text[], text[], text[], text[]) TO roar_client, roar_learner;
"""


# What 0007 replaced, as 0001, 0004 and 0006 defined it (frozen history, restored by the downgrade)
SOURCES = "'observed', 'mined', 'planner', 'sim', 'predicted'"
OBSERVATION_SOURCES = "'observed', 'mined', 'planner', 'sim'"

DOWNGRADE_OWNER = f"""
CREATE OR REPLACE FUNCTION roar.refuse_batch(problem text, hint text DEFAULT NULL) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
    IF problem IS NOT NULL THEN
        RAISE EXCEPTION 'batch refused, nothing written: %', problem
            USING ERRCODE = 'check_violation', HINT = coalesce(hint, '');
    END IF;
END
$$;

CREATE OR REPLACE FUNCTION roar.normalize_name(raw text, what text) RETURNS text
LANGUAGE plpgsql IMMUTABLE AS $$
DECLARE
    cleaned text := regexp_replace(lower(btrim(raw)), '\\s+', ' ', 'g');
BEGIN
    IF cleaned IS NULL OR cleaned = '' THEN
        RAISE EXCEPTION '% name must be non-empty', what
            USING ERRCODE = 'check_violation';
    END IF;
    RETURN cleaned;
END
$$;

CREATE OR REPLACE FUNCTION roar.check_confidence(confidence double precision) RETURNS void
LANGUAGE plpgsql IMMUTABLE AS $$
BEGIN
    IF confidence IS NOT NULL AND NOT (confidence >= 0 AND confidence <= 1) THEN
        RAISE EXCEPTION 'confidence must be a number in [0, 1], got %', confidence
            USING ERRCODE = 'check_violation';
    END IF;
END
$$;

CREATE FUNCTION roar.known_action(action_name text) RETURNS roar.action
LANGUAGE plpgsql STABLE AS $$
DECLARE
    registered roar.action;
BEGIN
    SELECT * INTO registered FROM roar.action WHERE name = action_name;
    IF NOT FOUND THEN
        RAISE EXCEPTION 'unknown action "%"', action_name
            USING ERRCODE = 'foreign_key_violation',
                  HINT = 'register it first: INSERT INTO roar.action (name, arity, roles, effects) VALUES (...)';
    END IF;
    RETURN registered;
END
$$;

CREATE OR REPLACE FUNCTION roar.object_action_insert() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NEW.score IS NOT NULL AND NOT (NEW.score >= 0 AND NEW.score <= 1) THEN
        RAISE EXCEPTION 'score must be a number in [0, 1], got %', NEW.score
            USING ERRCODE = 'check_violation';
    END IF;
    INSERT INTO roar.action_object AS existing (action, role, object, relation, confidence, source)
    VALUES (NEW.action, NEW.preposition, NEW.object,
            NEW.score >= 0.5, greatest(NEW.score, 1 - NEW.score),
            coalesce(nullif(current_setting('roar.source', true), ''), 'observed'))
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence;
    RETURN NEW;
END
$$;

CREATE OR REPLACE FUNCTION roar.decide_provenance(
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

CREATE OR REPLACE FUNCTION roar.object_action_update() RETURNS trigger LANGUAGE plpgsql AS $$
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

CREATE OR REPLACE FUNCTION roar.check_batch_shape(lengths integer[], sources text[]) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
    IF (SELECT count(DISTINCT coalesce(n, 0)) FROM unnest(lengths) AS n) > 1 THEN
        PERFORM roar.refuse_batch(format('the column arrays differ in length (%s)', array_to_string(lengths, ', ')));
    END IF;
    PERFORM roar.refuse_batch((
        SELECT format('source %s: a batch holds observations (%s); only roar_learner writes predictions',
                      quote_literal(s), '{OBSERVATION_SOURCES.replace("'", "")}')
        FROM unnest(sources) AS s WHERE s NOT IN ({OBSERVATION_SOURCES}) LIMIT 1));
END
$$;

ALTER TABLE roar.action_object DROP CONSTRAINT action_object_source_known,
    ADD CONSTRAINT action_object_source_known CHECK (source IN ({SOURCES})),
    DROP CONSTRAINT action_object_confidence_in_unit_interval,
    ADD CONSTRAINT action_object_confidence_in_unit_interval CHECK (confidence >= 0 AND confidence <= 1);

ALTER TABLE roar.object_feature DROP CONSTRAINT object_feature_source_known,
    ADD CONSTRAINT object_feature_source_known CHECK (source IN ({SOURCES})),
    DROP CONSTRAINT object_feature_confidence_in_unit_interval,
    ADD CONSTRAINT object_feature_confidence_in_unit_interval CHECK (confidence >= 0 AND confidence <= 1);

ALTER TABLE roar.interaction DROP CONSTRAINT interaction_source_known,
    ADD CONSTRAINT interaction_source_known CHECK (source IN ({SOURCES})),
    DROP CONSTRAINT interaction_confidence_in_unit_interval,
    ADD CONSTRAINT interaction_confidence_in_unit_interval CHECK (confidence >= 0 AND confidence <= 1);

ALTER TABLE roar.object DROP CONSTRAINT object_name_normalized,
    ADD CONSTRAINT object_name_normalized CHECK (name = lower(btrim(name)) AND name <> '');

ALTER TABLE roar.action DROP CONSTRAINT action_name_normalized,
    ADD CONSTRAINT action_name_normalized CHECK (name = lower(btrim(name)) AND name <> '');

ALTER TABLE roar.feature DROP CONSTRAINT feature_name_normalized,
    ADD CONSTRAINT feature_name_normalized CHECK (name = lower(btrim(name)) AND name <> '');

ALTER TABLE roar.object_feature DROP CONSTRAINT object_feature_value_finite,
    ADD CONSTRAINT object_feature_value_finite CHECK (value IS NULL OR value NOT IN ('NaN', 'Infinity', '-Infinity'));
ALTER TABLE roar.cell_prediction DROP CONSTRAINT cell_prediction_confidence_in_unit_interval,
    ADD CONSTRAINT cell_prediction_confidence_in_unit_interval CHECK (confidence >= 0 AND confidence <= 1);

DROP FUNCTION roar.blank_names(text[], text);
DROP FUNCTION roar.action_object_problems(text[], text[], text[], text[]);
DROP FUNCTION roar.object_feature_problems(text[], text[], boolean[], double precision[], text[]);
DROP FUNCTION roar.interaction_problems(text[], text[], text[], text[], text[]);
DROP FUNCTION roar.raise_problem(text, text[]);
DROP FUNCTION roar.problem_message(text, text[], text);
DROP FUNCTION roar.finite(double precision);
DROP FUNCTION roar.valid_confidence(double precision);
DROP FUNCTION roar.confidence_range();
DROP FUNCTION roar.observation_sources();
DROP FUNCTION roar.sources();
"""

DOWNGRADE_MERGES = """
CREATE OR REPLACE FUNCTION roar.merge_action_object(
    actions text[], roles text[], objects text[], relations boolean[], confidences real[], sources text[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),
        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);
    CREATE TEMP TABLE roar_merge ON COMMIT DROP AS
    SELECT n, roar.clean_name(a) AS action, roar.clean_name(r) AS role, roar.clean_name(o) AS object,
           rel AS relation, conf AS confidence, coalesce(src, 'observed') AS source
    FROM unnest(actions, roles, objects, relations, confidences, sources) WITH ORDINALITY AS u(a, r, o, rel, conf, src, n);
    PERFORM roar.refuse_batch((
        SELECT CASE WHEN m.action IS NULL THEN format('row %s: action name must be non-empty', m.n)
                    WHEN m.object IS NULL THEN format('row %s: object name must be non-empty', m.n)
                    WHEN a.name IS NULL THEN format('row %s: unknown action %s', m.n, quote_literal(m.action))
                    ELSE format('row %s: action %s has no role %s (declared: %s)', m.n, quote_literal(a.name),
                                quote_literal(m.role), array_to_string(a.roles, ', ')) END
        FROM roar_merge m LEFT JOIN roar.action a ON a.name = m.action
        WHERE m.action IS NULL OR m.object IS NULL OR a.name IS NULL
           OR (m.role IS NOT NULL AND NOT m.role = ANY (a.roles))
        ORDER BY m.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT object FROM roar_merge));
    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)
    SELECT action, role, object, relation, confidence, source FROM roar_merge ORDER BY n
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = now()
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    DROP TABLE roar_merge;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_object_feature(
    objects text[], features text[], relations boolean[], vals double precision[], confidences real[],
    sources text[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(objects), cardinality(features), cardinality(relations),
        cardinality(vals), cardinality(confidences), cardinality(sources)], sources);
    CREATE TEMP TABLE roar_merge ON COMMIT DROP AS
    SELECT n, roar.clean_name(o) AS object, roar.clean_name(f) AS feature, rel AS relation, v AS value,
           conf AS confidence, coalesce(src, 'observed') AS source,
           CASE WHEN v IS NOT NULL THEN 'numeric' WHEN rel IS NOT NULL THEN 'boolean' END AS kind
    FROM unnest(objects, features, relations, vals, confidences, sources) WITH ORDINALITY AS u(o, f, rel, v, conf, src, n);
    PERFORM roar.refuse_batch((
        SELECT CASE WHEN m.object IS NULL THEN format('row %s: object name must be non-empty', m.n)
                    WHEN m.feature IS NULL THEN format('row %s: feature name must be non-empty', m.n)
                    ELSE format('row %s: feature %s is %s, set %s instead', m.n, quote_literal(m.feature), f.kind,
                                CASE f.kind WHEN 'boolean' THEN 'relation' ELSE 'value' END) END
        FROM roar_merge m LEFT JOIN roar.feature f ON f.name = m.feature
        WHERE m.object IS NULL OR m.feature IS NULL OR (m.kind IS NOT NULL AND f.kind IS NOT NULL AND m.kind <> f.kind)
        ORDER BY m.n LIMIT 1));
    PERFORM roar.refuse_batch((
        SELECT format('feature %s is given both values and relations', quote_literal(feature))
        FROM roar_merge WHERE kind IS NOT NULL GROUP BY feature HAVING count(DISTINCT kind) > 1 LIMIT 1));
    INSERT INTO roar.feature (name, kind)
    SELECT feature, coalesce(max(kind), 'boolean') FROM roar_merge GROUP BY feature ON CONFLICT (name) DO NOTHING;
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT object FROM roar_merge));
    INSERT INTO roar.object_feature AS t (object, feature, relation, value, confidence, source)
    SELECT object, feature, relation, value, confidence, source FROM roar_merge ORDER BY n
    ON CONFLICT ON CONSTRAINT object_feature_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, value = EXCLUDED.value, confidence = EXCLUDED.confidence,
                  updated_at = now()
    WHERE (t.relation, t.value, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.value, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    DROP TABLE roar_merge;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_interaction(
    actions text[], objects text[], other_objects text[], effects text[], confidences real[], sources text[],
    measurements jsonb[])
RETURNS bigint LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(objects), cardinality(other_objects),
        cardinality(effects), cardinality(confidences), cardinality(sources), cardinality(measurements)], sources);
    CREATE TEMP TABLE roar_merge ON COMMIT DROP AS
    SELECT n, roar.clean_name(a) AS action, roar.clean_name(o) AS object, roar.clean_name(oo) AS other_object,
           roar.clean_name(e) AS effect, conf AS confidence, coalesce(src, 'observed') AS source, d AS details
    FROM unnest(actions, objects, other_objects, effects, confidences, sources, measurements)
         WITH ORDINALITY AS u(a, o, oo, e, conf, src, d, n);
    PERFORM roar.refuse_batch((
        SELECT CASE WHEN m.action IS NULL THEN format('row %s: action name must be non-empty', m.n)
                    WHEN m.object IS NULL THEN format('row %s: object name must be non-empty', m.n)
                    WHEN a.name IS NULL THEN format('row %s: unknown action %s', m.n, quote_literal(m.action))
                    WHEN a.arity = 2 AND m.other_object IS NULL
                        THEN format('row %s: action %s acts on a pair: other_object is required', m.n,
                                    quote_literal(a.name))
                    WHEN a.arity = 1 AND m.other_object IS NOT NULL
                        THEN format('row %s: action %s acts on one object: other_object must be empty', m.n,
                                    quote_literal(a.name))
                    ELSE format('row %s: effect %s is not declared for action %s (declared: %s)', m.n,
                                quote_literal(m.effect), quote_literal(a.name), array_to_string(a.effects, ', ')) END
        FROM roar_merge m LEFT JOIN roar.action a ON a.name = m.action
        WHERE m.action IS NULL OR m.object IS NULL OR a.name IS NULL
           OR (a.arity = 2) <> (m.other_object IS NOT NULL)
           OR (m.effect IS NOT NULL AND NOT m.effect = ANY (a.effects))
        ORDER BY m.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT object FROM roar_merge UNION
                                        SELECT other_object FROM roar_merge WHERE other_object IS NOT NULL));
    INSERT INTO roar.interaction AS t (action, object, other_object, effect, confidence, source, details)
    SELECT action, object, other_object, effect, confidence, source, details FROM roar_merge ORDER BY n
    ON CONFLICT ON CONSTRAINT interaction_one_per_source
    DO UPDATE SET effect = EXCLUDED.effect, confidence = EXCLUDED.confidence, details = EXCLUDED.details,
                  updated_at = now()
    WHERE (t.effect, t.confidence, t.details) IS DISTINCT FROM (EXCLUDED.effect, EXCLUDED.confidence, EXCLUDED.details);
    GET DIAGNOSTICS written = ROW_COUNT;
    DROP TABLE roar_merge;
    RETURN written;
END
$$;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def upgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")  # the merge functions are its: only a member may replace them
    _as("roar_owner", VOCABULARY + CONSTRAINTS + PROBLEMS + TRIGGERS + BATCH_SHAPE + GRANTS)
    _as("roar_bulk_writer", MERGES)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")


def downgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")
    _as("roar_bulk_writer", DOWNGRADE_MERGES)
    _as("roar_owner", DOWNGRADE_OWNER)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")
