"""ROAR schema: registries, knowledge tables, provenance rules, outbox, views, roles.

Revision ID: 0001
Revises:
Create Date: 2026-12-13

Everything that makes ROAR safe lives here, in the database, so that psql,
psycopg, the REST API and the worker obey the same rules:

* names are normalised (trimmed, lower case) and must be non-empty;
* unknown actions, undeclared roles, unknown effect categories, confidences
  outside [0, 1] or NaN are rejected with a clear message;
* only ``roar_learner`` may write predictions (``source = 'predicted'`` or a
  ``model_run``); a client's write to a predicted cell turns it into an
  observation;
* every change of knowledge rows is recorded in the outbox ``roar.change`` in
  the same transaction and announced with ``NOTIFY roar_change``.
"""

from __future__ import annotations

from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

SOURCES = "'observed', 'mined', 'planner', 'sim', 'predicted'"

ROLES_AND_GRANTS_PRE = """
DO $$
BEGIN
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'roar_owner') THEN
        CREATE ROLE roar_owner NOLOGIN;
    END IF;
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'roar_client') THEN
        CREATE ROLE roar_client LOGIN;
    END IF;
    IF NOT EXISTS (SELECT FROM pg_roles WHERE rolname = 'roar_learner') THEN
        CREATE ROLE roar_learner LOGIN;
    END IF;
    EXECUTE format('GRANT CONNECT, CREATE, TEMPORARY ON DATABASE %I TO roar_owner', current_database());
    EXECUTE format('GRANT CONNECT, TEMPORARY ON DATABASE %I TO roar_client, roar_learner', current_database());
END
$$;
GRANT roar_owner TO CURRENT_USER;
GRANT USAGE, CREATE ON SCHEMA public TO roar_owner, roar_client;
SET LOCAL ROLE roar_owner;
"""

SCHEMA = f"""
CREATE SCHEMA roar;
COMMENT ON SCHEMA roar IS 'ROAR: repository of objects & attributes with roles';

-- ---------------------------------------------------------------- helpers
CREATE FUNCTION roar.normalize_name(raw text, what text) RETURNS text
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

CREATE FUNCTION roar.check_confidence(confidence double precision) RETURNS void
LANGUAGE plpgsql IMMUTABLE AS $$
BEGIN
    IF confidence IS NOT NULL AND NOT (confidence >= 0 AND confidence <= 1) THEN
        RAISE EXCEPTION 'confidence must be a number in [0, 1], got %', confidence
            USING ERRCODE = 'check_violation';
    END IF;
END
$$;

-- Provenance rule shared by every knowledge table. Returns the source to store.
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

-- ---------------------------------------------------------------- registries
CREATE TABLE roar.object (
    name        text PRIMARY KEY
                CONSTRAINT object_name_normalized CHECK (name = lower(btrim(name)) AND name <> ''),
    description text,
    created_at  timestamptz NOT NULL DEFAULT now()
);
COMMENT ON TABLE roar.object IS 'Known objects; rows are added automatically when knowledge names a new object.';

CREATE TABLE roar.action (
    name        text PRIMARY KEY
                CONSTRAINT action_name_normalized CHECK (name = lower(btrim(name)) AND name <> ''),
    arity       smallint NOT NULL DEFAULT 1 CONSTRAINT action_arity_1_or_2 CHECK (arity IN (1, 2)),
    roles       text[] NOT NULL DEFAULT '{{}}',
    effects     text[] NOT NULL DEFAULT '{{}}',
    description text
);
COMMENT ON TABLE roar.action IS
    'Known actions: arity (1 = one object, 2 = a pair), the roles (prepositions) an object may '
    'play besides the acted-on one, and the effect categories an interaction may have.';

CREATE TABLE roar.feature (
    name        text PRIMARY KEY
                CONSTRAINT feature_name_normalized CHECK (name = lower(btrim(name)) AND name <> ''),
    kind        text NOT NULL CONSTRAINT feature_kind_known CHECK (kind IN ('boolean', 'numeric')),
    description text
);

CREATE TABLE roar.predicate (
    name    text PRIMARY KEY CONSTRAINT predicate_name_nonempty CHECK (btrim(name) <> ''),
    action  text NOT NULL REFERENCES roar.action (name) ON UPDATE CASCADE,
    role    text,
    CONSTRAINT predicate_one_per_cell UNIQUE NULLS NOT DISTINCT (action, role)
);
COMMENT ON TABLE roar.predicate IS
    'Planning predicates and the (action, role) affordance each stands for, e.g. cutWith = (cut, with).';

CREATE FUNCTION roar.normalize_registry() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    NEW.name := roar.normalize_name(NEW.name, TG_ARGV[0]);
    RETURN NEW;
END
$$;
CREATE TRIGGER object_normalize BEFORE INSERT OR UPDATE ON roar.object
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_registry('object');
CREATE TRIGGER action_normalize BEFORE INSERT OR UPDATE ON roar.action
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_registry('action');
CREATE TRIGGER feature_normalize BEFORE INSERT OR UPDATE ON roar.feature
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_registry('feature');

CREATE FUNCTION roar.normalize_predicate() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    NEW.name := btrim(NEW.name);
    NEW.action := roar.normalize_name(NEW.action, 'action');
    IF NEW.role IS NOT NULL THEN
        NEW.role := roar.normalize_name(NEW.role, 'role');
    END IF;
    RETURN NEW;
END
$$;
CREATE TRIGGER predicate_normalize BEFORE INSERT OR UPDATE ON roar.predicate
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_predicate();

-- looks up an action, with a clear error when it is not registered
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

CREATE FUNCTION roar.ensure_object(object_name text) RETURNS void
LANGUAGE sql AS $$
    INSERT INTO roar.object (name) VALUES (object_name) ON CONFLICT (name) DO NOTHING;
$$;

-- ---------------------------------------------------------------- learner runs
CREATE TABLE roar.model_run (
    id              bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    table_name      text NOT NULL,
    learner         text NOT NULL,
    params          jsonb NOT NULL DEFAULT '{{}}',
    status          text NOT NULL DEFAULT 'running'
                    CONSTRAINT model_run_status_known
                    CHECK (status IN ('running', 'finished', 'failed', 'abandoned')),
    started_at      timestamptz NOT NULL DEFAULT now(),
    finished_at     timestamptz,
    rows_trained    integer,
    cells_predicted integer,
    metrics         jsonb NOT NULL DEFAULT '{{}}',
    worker          text
);
COMMENT ON TABLE roar.model_run IS 'One row per learner run: what was trained on, what was predicted, how well.';

-- ---------------------------------------------------------------- knowledge
CREATE TABLE roar.action_object (
    id          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    action      text NOT NULL REFERENCES roar.action (name) ON UPDATE CASCADE,
    role        text,
    object      text NOT NULL REFERENCES roar.object (name) ON UPDATE CASCADE,
    relation    boolean,
    confidence  real CONSTRAINT action_object_confidence_in_unit_interval
                CHECK (confidence >= 0 AND confidence <= 1),
    source      text NOT NULL DEFAULT 'observed'
                CONSTRAINT action_object_source_known CHECK (source IN ({SOURCES})),
    model_run   bigint REFERENCES roar.model_run (id),
    created_at  timestamptz NOT NULL DEFAULT now(),
    updated_at  timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT action_object_prediction_has_run CHECK ((source = 'predicted') = (model_run IS NOT NULL)),
    CONSTRAINT action_object_prediction_complete
        CHECK (source <> 'predicted' OR (relation IS NOT NULL AND confidence IS NOT NULL)),
    CONSTRAINT action_object_one_per_source UNIQUE NULLS NOT DISTINCT (action, role, object, source)
);
CREATE INDEX action_object_object ON roar.action_object (object);
COMMENT ON TABLE roar.action_object IS
    'Which object affords which action in which role: (cut, with, knife, true, 0.95). '
    'relation NULL = to be predicted. One row per (cell, source).';

CREATE TABLE roar.object_feature (
    id          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    object      text NOT NULL REFERENCES roar.object (name) ON UPDATE CASCADE,
    feature     text NOT NULL REFERENCES roar.feature (name) ON UPDATE CASCADE,
    relation    boolean,
    value       double precision
                CONSTRAINT object_feature_value_finite
                CHECK (value IS NULL OR value NOT IN ('NaN', 'Infinity', '-Infinity')),
    confidence  real CONSTRAINT object_feature_confidence_in_unit_interval
                CHECK (confidence >= 0 AND confidence <= 1),
    source      text NOT NULL DEFAULT 'observed'
                CONSTRAINT object_feature_source_known CHECK (source IN ({SOURCES})),
    model_run   bigint REFERENCES roar.model_run (id),
    created_at  timestamptz NOT NULL DEFAULT now(),
    updated_at  timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT object_feature_one_value CHECK (relation IS NULL OR value IS NULL),
    CONSTRAINT object_feature_prediction_has_run CHECK ((source = 'predicted') = (model_run IS NOT NULL)),
    CONSTRAINT object_feature_one_per_source UNIQUE (object, feature, source)
);
CREATE INDEX object_feature_feature ON roar.object_feature (feature);
COMMENT ON TABLE roar.object_feature IS
    'Object features: boolean ones in relation (cucumber, soft, true), numeric ones in value '
    '(sizes, shape-histogram bins). Both NULL = to be predicted.';

CREATE TABLE roar.interaction (
    id           bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    action       text NOT NULL REFERENCES roar.action (name) ON UPDATE CASCADE,
    object       text NOT NULL REFERENCES roar.object (name) ON UPDATE CASCADE,
    other_object text REFERENCES roar.object (name) ON UPDATE CASCADE,
    effect       text,
    confidence   real CONSTRAINT interaction_confidence_in_unit_interval
                 CHECK (confidence >= 0 AND confidence <= 1),
    source       text NOT NULL DEFAULT 'observed'
                 CONSTRAINT interaction_source_known CHECK (source IN ({SOURCES})),
    model_run    bigint REFERENCES roar.model_run (id),
    details      jsonb,
    created_at   timestamptz NOT NULL DEFAULT now(),
    updated_at   timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT interaction_prediction_has_run CHECK ((source = 'predicted') = (model_run IS NOT NULL)),
    CONSTRAINT interaction_one_per_source UNIQUE NULLS NOT DISTINCT (action, object, other_object, source)
);
CREATE INDEX interaction_other_object ON roar.interaction (other_object);
COMMENT ON TABLE roar.interaction IS
    'Effects of actions: object is the acted-on (for stack: the one below), other_object the '
    'second object (for stack: the released one above), NULL for single-object actions. '
    'effect NULL = to be predicted; details holds continuous measurements.';

-- ---------------------------------------------------------------- validation
CREATE FUNCTION roar.validate_action_object() RETURNS trigger LANGUAGE plpgsql AS $$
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

CREATE FUNCTION roar.validate_object_feature() RETURNS trigger LANGUAGE plpgsql AS $$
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

CREATE FUNCTION roar.validate_interaction() RETURNS trigger LANGUAGE plpgsql AS $$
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

CREATE TRIGGER action_object_validate BEFORE INSERT OR UPDATE ON roar.action_object
    FOR EACH ROW EXECUTE FUNCTION roar.validate_action_object();
CREATE TRIGGER object_feature_validate BEFORE INSERT OR UPDATE ON roar.object_feature
    FOR EACH ROW EXECUTE FUNCTION roar.validate_object_feature();
CREATE TRIGGER interaction_validate BEFORE INSERT OR UPDATE ON roar.interaction
    FOR EACH ROW EXECUTE FUNCTION roar.validate_interaction();

-- ---------------------------------------------------------------- outbox
CREATE TABLE roar.change (
    id          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    table_name  text NOT NULL,
    op          text NOT NULL CONSTRAINT change_op_known CHECK (op IN ('INSERT', 'UPDATE', 'DELETE')),
    keys        jsonb NOT NULL,
    txid        xid8 NOT NULL DEFAULT pg_current_xact_id(),
    created_at  timestamptz NOT NULL DEFAULT now()
);
CREATE INDEX change_table ON roar.change (table_name, id);
COMMENT ON TABLE roar.change IS
    'Durable outbox: one row per changed knowledge row, written in the same transaction. '
    'NOTIFY roar_change only wakes the worker; this table is the record of work.';

-- Statement-level trigger with a transition table: one INSERT ... SELECT per
-- statement, however many rows it touched. TG_ARGV[0] says whether rows whose
-- source is 'predicted' are skipped (the learner's own writes are not news);
-- the remaining arguments name the key columns recorded for each row.
CREATE FUNCTION roar.record_change() RETURNS trigger
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    qualified text := quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME);
    key_columns text[] := TG_ARGV[1:];
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
BEGIN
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
"""

CHANGE_TRIGGERS = "".join(
    f"""
CREATE TRIGGER {table}_change_{op.lower()} AFTER {op} ON roar.{table}
    REFERENCING {"OLD" if op == "DELETE" else "NEW"} TABLE AS changed_rows
    FOR EACH STATEMENT EXECUTE FUNCTION roar.record_change('skip_predicted', {keys});
"""
    for table, keys in (
        ("action_object", "'action', 'role', 'object'"),
        ("object_feature", "'object', 'feature'"),
        ("interaction", "'action', 'object', 'other_object'"),
    )
    for op in ("INSERT", "UPDATE", "DELETE")
)

VIEWS = """
-- One row per (action, role, object) cell: observations first (each one a vote
-- P(true) = confidence if relation else 1 - confidence, averaged), else the
-- learner's prediction, else the cell is missing.
CREATE VIEW roar.affordance AS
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
COMMENT ON VIEW roar.affordance IS
    'Consolidated answer per (action, role, object): observations first, else the prediction.';

-- The seed report's table shape (object, action, preposition, score).
-- score = probability that the object affords the action in that role.
CREATE VIEW public.object_action AS
SELECT object, action, role AS preposition, p_true AS score
FROM roar.affordance;

CREATE FUNCTION roar.object_action_insert() RETURNS trigger LANGUAGE plpgsql AS $$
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
CREATE TRIGGER object_action_insert INSTEAD OF INSERT ON public.object_action
    FOR EACH ROW EXECUTE FUNCTION roar.object_action_insert();
COMMENT ON VIEW public.object_action IS
    'The seed report''s object_action table as a view over ROAR; INSERTs land in roar.action_object '
    '(source from the roar.source setting, default observed).';
"""

GRANTS = """
GRANT USAGE ON SCHEMA roar TO roar_client, roar_learner;
GRANT SELECT ON ALL TABLES IN SCHEMA roar TO roar_client, roar_learner;
GRANT INSERT, UPDATE, DELETE ON roar.action_object, roar.object_feature, roar.interaction
    TO roar_client, roar_learner;
GRANT INSERT, UPDATE ON roar.object, roar.action, roar.feature, roar.predicate TO roar_client;
GRANT INSERT ON roar.object, roar.feature TO roar_learner;
GRANT INSERT, UPDATE ON roar.model_run TO roar_learner;
GRANT SELECT, INSERT ON public.object_action TO roar_client;
GRANT SELECT ON public.object_action TO roar_learner;
"""

REGISTRY = """
INSERT INTO roar.action (name, arity, roles, effects, description) VALUES
  ('cut',        1, '{with,on,in,into,from,with_by}', '{}', 'cut an object (role with: the tool; on: the surface)'),
  ('chop',       1, '{with,on}',                      '{}', 'chop an object'),
  ('drop',       1, '{from,into,in,with,on}',         '{}', 'drop an object from/into something'),
  ('pick place', 1, '{from,to,with,on}',              '{}', 'pick an object and place it elsewhere'),
  ('pour',       1, '{to,into,in,on,onto,from,with}', '{}', 'pour from one container into another'),
  ('stir',       1, '{with,in,into}',                 '{}', 'stir a container''s content'),
  ('get',        1, '{from,with_by}',                 '{}', 'get something from somewhere'),
  ('drain',      1, '{from,with_by}',                 '{}', 'drain liquid from something'),
  ('roll',       1, '{in,on}',                        '{}', 'roll an object'),
  ('place',      1, '{in,on,into}',                   '{}', 'place an object'),
  ('put',        1, '{in,into,on,onto,with_by}',      '{}', 'put an object somewhere'),
  ('cook',       1, '{on,in,with_by}',                '{}', 'cook food'),
  ('mix',        1, '{with,with_by,in}',              '{}', 'mix ingredients'),
  ('front-poke', 1, '{}', '{pushed,rolled,toppled,resisted,nothing}', 'poke the object from the front'),
  ('side-poke',  1, '{}', '{pushed,rolled,toppled,resisted,nothing}', 'poke the object from the side'),
  ('top-poke',   1, '{}', '{pushed,rolled,toppled,resisted,nothing}', 'poke the object from above'),
  ('push',       1, '{}', '{pushed,rolled,toppled,resisted,nothing}', 'sweep the object along the table'),
  ('stack',      2, '{}', '{piled-up,inserted-in,covered,tumbled-over}',
   'release other_object above object; object is the one below');
"""


def _execute(sql: str) -> None:
    """Run a multi-statement script on the raw psycopg connection of the migration.

    Going below SQLAlchemy keeps ``:name`` and ``%`` in PL/pgSQL bodies literal.
    """
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(ROLES_AND_GRANTS_PRE)
    _execute(SCHEMA)
    _execute(CHANGE_TRIGGERS)
    _execute(VIEWS)
    _execute(GRANTS)
    _execute(REGISTRY)
    _execute("RESET ROLE;")


def downgrade() -> None:
    _execute("DROP VIEW IF EXISTS public.object_action; DROP SCHEMA IF EXISTS roar CASCADE;")
