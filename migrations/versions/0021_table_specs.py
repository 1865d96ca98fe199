"""The knowledge tables' rule, merge and row-validation functions, as roar/db/table_sql.py renders them from the specs.

Revision ID: 0021
Revises: 0019
Create Date: 2026-12-20

Issue 24 (item 1): a kind of knowledge table is one :class:`roar.tables.TableSpec`, and the SQL around its cells
is rendered from it (``roar.db.table_sql``). The functions the migrations installed so far were written by hand,
each kind with its own spacing and local names, so the rendered text could not equal them; this migration
installs the rendered ones, and ``tests/db/test_table_sql.py`` checks from here on that what is installed is what
the specs render (a change to a spec is a new migration, whose text ``python -m roar.db.table_sql`` prints).

The rules, their order and their wording are those of before. One thing moved: ``roar.validate_object_feature``
checks a row's rules before its confidence and value, as the other two kinds (and every merge) always did, so
a client's row with two problems is told the same first one by all three.

The text below is frozen (a migration is history); the test compares it, installed, with the renderer.
"""

from __future__ import annotations

from alembic import op

revision = "0021"
down_revision = "0020"
branch_labels = None
depends_on = None

# rendered by roar.db.table_sql at this revision: owned by roar_owner (the rules, the row validations) ...
OWNED = r"""
CREATE OR REPLACE FUNCTION roar.action_object_problems(actions text[], roles text[], objects text[], sources text[]) RETURNS TABLE(n bigint, code text, args text[])
    LANGUAGE sql STABLE
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
    WITH c AS (SELECT u.*, a.name AS known, a.roles AS declared
               FROM unnest(actions, roles, objects, sources)
                    WITH ORDINALITY AS u(action, role, object, source, n)
               LEFT JOIN roar.action a ON a.name = u.action)
    SELECT n, 'empty', ARRAY['action'] FROM c WHERE action IS NULL
    UNION ALL SELECT n, 'empty', ARRAY['object'] FROM c WHERE object IS NULL
    UNION ALL SELECT n, 'unknown_action', ARRAY[action] FROM c WHERE action IS NOT NULL AND known IS NULL
    UNION ALL SELECT n, 'undeclared_role', ARRAY[action, role, array_to_string(declared, ', ')] FROM c
              WHERE known IS NOT NULL AND role IS NOT NULL AND NOT role = ANY (declared)
    UNION ALL SELECT d.n, 'duplicate', ARRAY[g.first::text]
              FROM (SELECT min(c.n) AS first, array_agg(c.n) AS ns FROM c
                    GROUP BY action, role, object, source HAVING count(*) > 1) g, unnest(g.ns) AS d(n)
              WHERE d.n <> g.first
$$;

CREATE OR REPLACE FUNCTION roar.validate_action_object() RETURNS trigger
    LANGUAGE plpgsql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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

CREATE OR REPLACE FUNCTION roar.object_feature_problems(objects text[], features text[], relations boolean[], vals double precision[], sources text[]) RETURNS TABLE(n bigint, code text, args text[])
    LANGUAGE sql STABLE
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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

CREATE OR REPLACE FUNCTION roar.validate_object_feature() RETURNS trigger
    LANGUAGE plpgsql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    decided roar.provenance;
    updating boolean := TG_OP = 'UPDATE';
BEGIN
    NEW.object := roar.normalize_name(NEW.object, 'object');
    NEW.feature := roar.normalize_name(NEW.feature, 'feature');
    PERFORM roar.raise_problem(p.code, p.args)
    FROM roar.object_feature_problems(ARRAY[NEW.object], ARRAY[NEW.feature], ARRAY[NEW.relation], ARRAY[NEW.value], ARRAY[NEW.source]) p
    LIMIT 1;
    PERFORM roar.check_confidence(NEW.confidence);
    IF NOT roar.finite(NEW.value) THEN
        PERFORM roar.raise_problem('not_finite', ARRAY['feature value', NEW.value::text]);
    END IF;
    PERFORM roar.ensure_feature(NEW.feature, CASE WHEN NEW.value IS NOT NULL THEN 'numeric' ELSE 'boolean' END);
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

CREATE OR REPLACE FUNCTION roar.interaction_problems(actions text[], objects text[], other_objects text[], effects text[], sources text[]) RETURNS TABLE(n bigint, code text, args text[])
    LANGUAGE sql STABLE
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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

CREATE OR REPLACE FUNCTION roar.validate_interaction() RETURNS trigger
    LANGUAGE plpgsql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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
    FROM roar.interaction_problems(ARRAY[NEW.action], ARRAY[NEW.object], ARRAY[NEW.other_object], ARRAY[NEW.effect], ARRAY[NEW.source]) p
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
"""

# ... and by roar_bulk_writer (the merges, SECURITY DEFINER)
MERGES = r"""
CREATE OR REPLACE FUNCTION roar.merge_action_object(actions text[], roles text[], objects text[], relations boolean[], confidences real[], sources text[]) RETURNS bigint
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
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects), cardinality(relations), cardinality(confidences), cardinality(sources)], sources);
    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n), array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO a, r, o, s
    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)
              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)
    SELECT u.action, u.role, u.object, u.relation, u.confidence, u.source
    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(action, role, object, relation, confidence, source, n)
    ORDER BY u.action, u.role, u.object, u.source  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_object_feature(objects text[], features text[], relations boolean[], vals double precision[], confidences real[], sources text[]) RETURNS bigint
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    written bigint;
    o text[];
    f text[];
    s text[];
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(objects), cardinality(features), cardinality(relations), cardinality(vals), cardinality(confidences), cardinality(sources)], sources);
    SELECT array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(roar.clean_name(u.f) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO o, f, s
    FROM unnest(objects, features, sources) WITH ORDINALITY AS u(o, f, s, n);
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.object_feature_problems(o, f, relations, vals, s)) p ORDER BY p.n LIMIT 1));
    INSERT INTO roar.feature (name, kind)
    SELECT u.f, coalesce(max(CASE WHEN u.v IS NOT NULL THEN 'numeric' WHEN u.rel IS NOT NULL THEN 'boolean' END),
                         'boolean')
    FROM unnest(f, relations, vals) AS u(f, rel, v) GROUP BY u.f ON CONFLICT (name) DO NOTHING;
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
    INSERT INTO roar.object_feature AS t (object, feature, relation, value, confidence, source)
    SELECT u.object, u.feature, u.relation, u.value, u.confidence, u.source
    FROM unnest(o, f, relations, vals, confidences, s) WITH ORDINALITY AS u(object, feature, relation, value, confidence, source, n)
    ORDER BY u.object, u.feature, u.source  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT object_feature_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, value = EXCLUDED.value, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.value, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.value, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;

CREATE OR REPLACE FUNCTION roar.merge_interaction(actions text[], objects text[], other_objects text[], effects text[], confidences real[], sources text[], measurements jsonb[]) RETURNS bigint
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
DECLARE
    written bigint;
    a text[];
    o text[];
    oo text[];
    e text[];
    s text[];
BEGIN
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(objects), cardinality(other_objects), cardinality(effects), cardinality(confidences), cardinality(sources), cardinality(measurements)], sources);
    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(roar.clean_name(u.oo) ORDER BY u.n), array_agg(roar.clean_name(u.e) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO a, o, oo, e, s
    FROM unnest(actions, objects, other_objects, effects, sources) WITH ORDINALITY AS u(a, o, oo, e, s, n);
    PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.interaction_problems(a, o, oo, e, s)
              UNION ALL SELECT * FROM roar.blank_names(other_objects, 'other_object')
              UNION ALL SELECT * FROM roar.blank_names(effects, 'effect')) p ORDER BY p.n LIMIT 1));
    PERFORM roar.register_objects(ARRAY(SELECT x FROM unnest(o) AS x UNION SELECT x FROM unnest(oo) AS x WHERE x IS NOT NULL));
    INSERT INTO roar.interaction AS t (action, object, other_object, effect, confidence, source, details)
    SELECT u.action, u.object, u.other_object, u.effect, u.confidence, u.source, u.details
    FROM unnest(a, o, oo, e, confidences, s, measurements) WITH ORDINALITY AS u(action, object, other_object, effect, confidence, source, details, n)
    ORDER BY u.action, u.object, u.other_object, u.source  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT interaction_one_per_source
    DO UPDATE SET effect = EXCLUDED.effect, confidence = EXCLUDED.confidence, details = EXCLUDED.details, updated_at = EXCLUDED.updated_at
    WHERE (t.effect, t.confidence, t.details) IS DISTINCT FROM (EXCLUDED.effect, EXCLUDED.confidence, EXCLUDED.details);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;
"""

# the definitions of 0019, as pg_get_functiondef printed them
PREVIOUS_OWNED = r"""
CREATE OR REPLACE FUNCTION roar.action_object_problems(actions text[], roles text[], objects text[], sources text[])
 RETURNS TABLE(n bigint, code text, args text[])
 LANGUAGE sql
 STABLE
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
$function$;

CREATE OR REPLACE FUNCTION roar.validate_action_object()
 RETURNS trigger
 LANGUAGE plpgsql
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
$function$;

CREATE OR REPLACE FUNCTION roar.object_feature_problems(objects text[], features text[], relations boolean[], vals double precision[], sources text[])
 RETURNS TABLE(n bigint, code text, args text[])
 LANGUAGE sql
 STABLE
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
$function$;

CREATE OR REPLACE FUNCTION roar.validate_object_feature()
 RETURNS trigger
 LANGUAGE plpgsql
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
    PERFORM roar.ensure_feature(NEW.feature, CASE WHEN NEW.value IS NOT NULL THEN 'numeric' ELSE 'boolean' END);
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
$function$;

CREATE OR REPLACE FUNCTION roar.interaction_problems(actions text[], objects text[], other_objects text[], effects text[], sources text[])
 RETURNS TABLE(n bigint, code text, args text[])
 LANGUAGE sql
 STABLE
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
$function$;

CREATE OR REPLACE FUNCTION roar.validate_interaction()
 RETURNS trigger
 LANGUAGE plpgsql
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
$function$;
"""

PREVIOUS_MERGES = r"""
CREATE OR REPLACE FUNCTION roar.merge_action_object(actions text[], roles text[], objects text[], relations boolean[], confidences real[], sources text[])
 RETURNS bigint
 LANGUAGE plpgsql
 SECURITY DEFINER
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$function$;

CREATE OR REPLACE FUNCTION roar.merge_object_feature(objects text[], features text[], relations boolean[], vals double precision[], confidences real[], sources text[])
 RETURNS bigint
 LANGUAGE plpgsql
 SECURITY DEFINER
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
                  updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.value, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.value, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$function$;

CREATE OR REPLACE FUNCTION roar.merge_interaction(actions text[], objects text[], other_objects text[], effects text[], confidences real[], sources text[], measurements jsonb[])
 RETURNS bigint
 LANGUAGE plpgsql
 SECURITY DEFINER
 SET search_path TO 'pg_catalog', 'pg_temp'
AS $function$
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
                  updated_at = EXCLUDED.updated_at
    WHERE (t.effect, t.confidence, t.details) IS DISTINCT FROM (EXCLUDED.effect, EXCLUDED.confidence, EXCLUDED.details);
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$function$;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def upgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")  # to replace the functions it owns; revoked at the end
    _as("roar_owner", OWNED)
    _as("roar_bulk_writer", MERGES)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")


def downgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")
    _as("roar_owner", PREVIOUS_OWNED)
    _as("roar_bulk_writer", PREVIOUS_MERGES)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")
