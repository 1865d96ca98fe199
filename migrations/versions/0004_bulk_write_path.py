"""A set-based write path for bulk observations, and a cheaper outbox.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13

Measured on 20,000 action_object rows (docs/benchmarks.md), the row-by-row
rules of 0001 cost more than the insert itself: the BEFORE ROW validation
trigger ~16 µs a row, the outbox's per-row ``jsonb_object_agg`` ~19 µs a row,
against ~6 µs for the insert with its indexes.

* ``roar.merge_action_object / merge_object_feature / merge_interaction``
  take a batch as arrays and enforce the same rules as the row triggers, once
  per batch: names normalised and non-empty, actions known, roles and effects
  declared, feature kinds respected, objects and features registered,
  observations only (never ``predicted``), then one upsert. They run as
  ``roar_bulk_writer``, a role nobody can log in as or switch to, and the row
  triggers step aside for that role alone -- so the only way past the row
  rules is through functions that apply the same rules to the whole batch.
  Confidence ranges and finiteness stay with the tables' CHECK constraints and
  integrity with the foreign keys, which apply to every write.
* The outbox trigger builds each row's keys with ``jsonb_build_object`` of
  the key columns instead of aggregating over ``to_jsonb`` of the whole row.

The importer (``roar import``, ``POST /v1/observations``, the simulator's
storage) calls the merge functions after its own row-numbered validation;
anything it did not catch is still refused here, with nothing written.
"""

from __future__ import annotations

from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

OBSERVATION_SOURCES = "'observed', 'mined', 'planner', 'sim'"

UPGRADE = f"""
DO $$
BEGIN
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'roar_bulk_writer') THEN
        CREATE ROLE roar_bulk_writer NOLOGIN;
    END IF;
END
$$;
GRANT roar_bulk_writer TO CURRENT_USER;  -- to hand it the functions below; revoked at the end

SET LOCAL ROLE roar_owner;

-- ---------------------------------------------------------------- cheaper outbox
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

-- ---------------------------------------------------------------- shared checks
-- normalised name, NULL when empty (the caller decides whether NULL is allowed)
CREATE FUNCTION roar.clean_name(raw text) RETURNS text
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT nullif(regexp_replace(lower(btrim(raw)), '\\s+', ' ', 'g'), '')
$$;

CREATE FUNCTION roar.refuse_batch(problem text, hint text DEFAULT NULL) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
    IF problem IS NOT NULL THEN
        RAISE EXCEPTION 'batch refused, nothing written: %', problem
            USING ERRCODE = 'check_violation', HINT = coalesce(hint, '');
    END IF;
END
$$;

-- the names not yet registered, registered (looking first is far cheaper than ON CONFLICT for names that exist)
CREATE FUNCTION roar.register_objects(names text[]) RETURNS void
LANGUAGE sql AS $$
    INSERT INTO roar.object (name)
    SELECT n FROM unnest(names) AS n WHERE NOT EXISTS (SELECT 1 FROM roar.object o WHERE o.name = n)
    ON CONFLICT (name) DO NOTHING
$$;

CREATE FUNCTION roar.check_batch_shape(lengths integer[], sources text[]) RETURNS void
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

-- ---------------------------------------------------------------- action_object
CREATE FUNCTION roar.merge_action_object(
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

-- ---------------------------------------------------------------- object_feature
CREATE FUNCTION roar.merge_object_feature(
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

-- ---------------------------------------------------------------- interaction
CREATE FUNCTION roar.merge_interaction(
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

-- ---------------------------------------------------------------- the role and the triggers
GRANT USAGE, CREATE ON SCHEMA roar TO roar_bulk_writer;
GRANT SELECT, INSERT, UPDATE ON roar.action_object, roar.object_feature, roar.interaction TO roar_bulk_writer;
GRANT SELECT, INSERT ON roar.object, roar.feature TO roar_bulk_writer;
GRANT SELECT ON roar.action TO roar_bulk_writer;
RESET ROLE;
DO $$
BEGIN
    EXECUTE format('GRANT TEMPORARY ON DATABASE %I TO roar_bulk_writer', current_database());
END
$$;
ALTER FUNCTION roar.merge_action_object(text[], text[], text[], boolean[], real[], text[]) OWNER TO roar_bulk_writer;
ALTER FUNCTION roar.merge_object_feature(text[], text[], boolean[], double precision[], real[], text[])
    OWNER TO roar_bulk_writer;
ALTER FUNCTION roar.merge_interaction(text[], text[], text[], text[], real[], text[], jsonb[]) OWNER TO roar_bulk_writer;
REVOKE ALL ON FUNCTION roar.merge_action_object(text[], text[], text[], boolean[], real[], text[]),
    roar.merge_object_feature(text[], text[], boolean[], double precision[], real[], text[]),
    roar.merge_interaction(text[], text[], text[], text[], real[], text[], jsonb[]) FROM PUBLIC;
GRANT EXECUTE ON FUNCTION roar.merge_action_object(text[], text[], text[], boolean[], real[], text[]),
    roar.merge_object_feature(text[], text[], boolean[], double precision[], real[], text[]),
    roar.merge_interaction(text[], text[], text[], text[], real[], text[], jsonb[]) TO roar_client;
SET LOCAL ROLE roar_owner;

-- the row rules step aside for the merge functions only: nobody else can act as roar_bulk_writer
DROP TRIGGER action_object_validate ON roar.action_object;
CREATE TRIGGER action_object_validate BEFORE INSERT OR UPDATE ON roar.action_object
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer') EXECUTE FUNCTION roar.validate_action_object();
DROP TRIGGER object_feature_validate ON roar.object_feature;
CREATE TRIGGER object_feature_validate BEFORE INSERT OR UPDATE ON roar.object_feature
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer') EXECUTE FUNCTION roar.validate_object_feature();
DROP TRIGGER interaction_validate ON roar.interaction;
CREATE TRIGGER interaction_validate BEFORE INSERT OR UPDATE ON roar.interaction
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer') EXECUTE FUNCTION roar.validate_interaction();
RESET ROLE;
REVOKE roar_bulk_writer FROM CURRENT_USER;
"""

DOWNGRADE = """
GRANT roar_bulk_writer TO CURRENT_USER;
SET LOCAL ROLE roar_owner;
DROP TRIGGER action_object_validate ON roar.action_object;
CREATE TRIGGER action_object_validate BEFORE INSERT OR UPDATE ON roar.action_object
    FOR EACH ROW EXECUTE FUNCTION roar.validate_action_object();
DROP TRIGGER object_feature_validate ON roar.object_feature;
CREATE TRIGGER object_feature_validate BEFORE INSERT OR UPDATE ON roar.object_feature
    FOR EACH ROW EXECUTE FUNCTION roar.validate_object_feature();
DROP TRIGGER interaction_validate ON roar.interaction;
CREATE TRIGGER interaction_validate BEFORE INSERT OR UPDATE ON roar.interaction
    FOR EACH ROW EXECUTE FUNCTION roar.validate_interaction();
RESET ROLE;
DROP FUNCTION roar.merge_action_object(text[], text[], text[], boolean[], real[], text[]);
DROP FUNCTION roar.merge_object_feature(text[], text[], boolean[], double precision[], real[], text[]);
DROP FUNCTION roar.merge_interaction(text[], text[], text[], text[], real[], text[], jsonb[]);
SET LOCAL ROLE roar_owner;
DROP FUNCTION roar.check_batch_shape(integer[], text[]);
DROP FUNCTION roar.register_objects(text[]);
DROP FUNCTION roar.refuse_batch(text, text);
DROP FUNCTION roar.clean_name(text);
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
RESET ROLE;
REVOKE roar_bulk_writer FROM CURRENT_USER;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
