"""What ROAR's schema needs to run on a Citus cluster as well as on one PostgreSQL.

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-19

Found by running ROAR on a real Citus 14 coordinator with two workers
(docs/scaling.md); each change holds on one node too, so both engines keep one
schema:

* the knowledge tables' primary keys include ``object``: Citus refuses a
  unique constraint of a distributed table without its distribution column,
  and nothing refers to these ids alone (a cell is named by its natural key,
  ``*_one_per_source``, which starts from the same columns);
* the outbox ``roar.change`` gets the ``object`` of each entry (empty for a
  watched table's), so that under Citus it is distributed by object beside
  the knowledge: a knowledge table's statement trigger runs on the shard, on a
  worker, and there it may write only shards of that worker -- the co-located
  outbox shard, in the writer's transaction; a coordinator table is out of its
  reach ("cannot execute a distributed query from a query on a shard");
* ``roar.record_change`` names the table, not the shard it fires on
  (``roar.citus_shard_of``), and sends no ``NOTIFY`` from a shard: PostgreSQL
  refuses to ``PREPARE`` a transaction that notified, so a notifying shard
  trigger made every write to more than one worker fail (Citus commits those
  in two phases). ROAR's own write paths notify on the coordinator instead
  (``roar.db.importer``); on one node the trigger notifies as before;
* ``roar.ensure_object`` (and the new ``roar.ensure_feature``, which
  ``roar.validate_object_feature`` now calls) registers a new object only where it can: a shard's
  trigger cannot write the reference table ``roar.object`` (that is a write to
  every node), so there an unknown object is refused with what to do;
* the merges set ``updated_at = EXCLUDED.updated_at`` (the proposed row's
  default, ``now()`` of the same transaction) instead of ``now()``: Citus
  refuses a function that is not ``IMMUTABLE`` in the ``DO UPDATE SET`` of an
  ``INSERT`` into a distributed table, and sends a PL/pgSQL variable there as
  an untyped parameter the workers cannot read;
* ``roar.register_objects`` finds the new names before inserting them: Citus
  locks every copy of a reference table exclusively for an ``INSERT ... SELECT``
  that reads it (or a multi-row ``VALUES ... ON CONFLICT``), and that lock needs
  ``UPDATE`` rights, which the merges' role ``roar_bulk_writer`` has not;
* ROAR registers planning predicates through ``roar.merge_predicates``, as
  ``roar_bulk_writer`` like the merges: in one transaction Citus refuses to let
  a second role touch the workers' copies of what another role modified
  ("modified in this transaction by a different user"), and where it does not
  refuse, the second role's connection waits for the first one's locks until
  Citus reports a distributed deadlock; the merges modify ``roar.object``;
* ``roar.fill_watched`` reads ROAR's last values of the cells it fills into a
  temporary table before updating the watched table: Citus refuses an UPDATE
  that reads a Citus table (``roar.cell_prediction``) and calls a ``STABLE``
  function (``to_jsonb``) on the updated table's columns;
* ``roar.affordance_column_factor`` (no primary key: its key holds a NULL
  role) gets ``REPLICA IDENTITY FULL``: a rebalance copies shards by logical
  replication, which Citus refuses for a table without a replica identity;
* ``roar.freshness`` counts the pending entries once per table instead of in
  a subquery per ``roar.refit_job`` row, which Citus does not plan over a
  distributed outbox;
* ``roar.guard_action_update`` (a trigger of the reference table
  ``roar.action``, which fires on every node's copy) checks the knowledge only
  on the coordinator, which reads every shard; a worker's copy could read only
  its own shards, and any other read is refused there; so does
  ``roar.guard_feature_update`` (0014) on ``roar.feature``;
* ``roar.categories_changed`` (0015), the taxonomy's outbox trigger, writes
  nothing when it fires on a shard (a node's copy of the taxonomy's
  reference tables): the rule of ``roar.record_change``, and there it has no
  object to route an entry by;
* ``roar.normalize_category`` (0015) tells the taxonomy's tables apart by the
  table a shard belongs to: on a shard ``TG_TABLE_NAME`` is the shard's name.
"""

from __future__ import annotations

from alembic import op

revision = "0016"
down_revision = "0015"
branch_labels = None
depends_on = None

KNOWLEDGE = ("action_object", "object_feature", "interaction")

HELPERS = r"""
CREATE FUNCTION roar.citus_shard_of(rel oid) RETURNS text
LANGUAGE plpgsql STABLE SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    shard bigint := substring((SELECT relname FROM pg_class WHERE oid = rel) FROM '_(\d+)$')::bigint;
    logical text;
BEGIN
    IF shard IS NULL OR to_regclass('pg_catalog.pg_dist_shard') IS NULL THEN
        RETURN NULL;
    END IF;
    EXECUTE 'SELECT format(''%I.%I'', n.nspname, c.relname) FROM pg_catalog.pg_dist_shard s '
            'JOIN pg_class c ON c.oid = s.logicalrelid JOIN pg_namespace n ON n.oid = c.relnamespace '
            'WHERE s.shardid = $1 AND c.relnamespace = (SELECT relnamespace FROM pg_class WHERE oid = $2) '
            'AND c.relname || ''_'' || s.shardid = (SELECT relname FROM pg_class WHERE oid = $2)'
        INTO logical USING shard, rel;
    RETURN logical;
END
$$;
COMMENT ON FUNCTION roar.citus_shard_of(oid) IS
    'The table (schema.name) whose Citus shard rel is; NULL when rel is no shard (or Citus is not installed).';

CREATE FUNCTION roar.on_citus_worker() RETURNS boolean
LANGUAGE plpgsql STABLE SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    coordinator boolean;
BEGIN
    IF to_regproc('pg_catalog.citus_is_coordinator') IS NULL THEN
        RETURN false;
    END IF;
    EXECUTE 'SELECT pg_catalog.citus_is_coordinator()' INTO coordinator;
    RETURN NOT coordinator;
END
$$;
COMMENT ON FUNCTION roar.on_citus_worker() IS 'True on a Citus worker node (where the shards'' triggers run).';
"""

OUTBOX = r"""
-- the one table without a primary key (its key holds a NULL role): a shard move copies rows by logical replication,
-- which Citus refuses for a table without a replica identity (a rebalance stopped at it)
ALTER TABLE roar.affordance_column_factor REPLICA IDENTITY FULL;
ALTER TABLE roar.role_category REPLICA IDENTITY FULL;  -- the same (0015): a rebalance stopped at it too

ALTER TABLE roar.change ADD COLUMN object text NOT NULL DEFAULT '';
COMMENT ON COLUMN roar.change.object IS
    'The object of the knowledge row (empty for a watched table): under Citus the outbox is distributed by it, '
    'beside the knowledge it records.';
UPDATE roar.change SET object = coalesce(keys ->> 'object', '')
 WHERE table_name IN ('roar.action_object', 'roar.object_feature', 'roar.interaction');
ALTER TABLE roar.change DROP CONSTRAINT change_pkey;
ALTER TABLE roar.change ADD PRIMARY KEY (object, id);

CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    shard_of text := roar.citus_shard_of(TG_RELID);
    qualified text := coalesce(shard_of, quote_ident(TG_TABLE_SCHEMA) || '.' || quote_ident(TG_TABLE_NAME));
    key_list text := (SELECT string_agg(format('%L, r.%I', k, k), ', ') FROM unnest(TG_ARGV[1:]) AS k);
    object_of text := CASE WHEN 'object' = ANY (TG_ARGV[1:]) THEN 'coalesce(r.object::text, '''')' ELSE '''''' END;
    row_filter text := CASE WHEN TG_ARGV[0] = 'skip_predicted' AND TG_OP <> 'DELETE'
                            THEN 'WHERE r.source IS DISTINCT FROM ''predicted''' ELSE '' END;
    recorded bigint;
    changed_keys jsonb[];
    changed_objects text[];
BEGIN
    IF EXISTS (SELECT 1 FROM pg_roles WHERE rolname = session_user AND NOT rolsuper)
       AND pg_has_role(session_user, 'roar_learner', 'MEMBER') THEN
        RETURN NULL;
    END IF;
    -- the rows are read out of the transition table first: on a shard, Citus plans an INSERT into the distributed
    -- outbox on its own and cannot see the trigger's transition table there ("could not find named tuplestore")
    EXECUTE format('SELECT array_agg(jsonb_build_object(%s)), array_agg(%s) FROM changed_rows AS r %s',
                   key_list, object_of, row_filter)
        INTO changed_keys, changed_objects;
    INSERT INTO roar.change (table_name, op, keys, object)
    SELECT qualified, TG_OP, u.k, u.o FROM unnest(changed_keys, changed_objects) AS u (k, o);
    GET DIAGNOSTICS recorded = ROW_COUNT;
    IF TG_OP = 'DELETE' AND TG_ARGV[0] = 'all' THEN
        EXECUTE format(
            'DELETE FROM roar.cell_prediction WHERE table_name = %L '
            'AND row_key IN (SELECT jsonb_build_object(%s) FROM changed_rows AS r)', qualified, key_list);
    END IF;
    IF recorded > 0 AND shard_of IS NULL THEN
        PERFORM pg_notify('roar_change', qualified);
    END IF;
    RETURN NULL;
END
$$;
"""

OBJECTS_AND_ACTIONS = r"""
CREATE OR REPLACE FUNCTION roar.register_objects(names text[]) RETURNS void
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    missing text[] := ARRAY(SELECT DISTINCT n FROM unnest(names) AS n
                            WHERE n IS NOT NULL AND NOT EXISTS (SELECT 1 FROM roar.object o WHERE o.name = n));
BEGIN
    -- the new names first, then an INSERT that reads no table: Citus takes an exclusive lock on every copy of a
    -- reference table for an INSERT ... SELECT that reads it, which needs UPDATE rights the merges' role lacks
    IF cardinality(missing) > 0 THEN
        INSERT INTO roar.object (name) SELECT unnest(missing) ON CONFLICT (name) DO NOTHING;
    END IF;
END
$$;

CREATE OR REPLACE FUNCTION roar.ensure_object(object_name text) RETURNS void
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    IF EXISTS (SELECT 1 FROM roar.object WHERE name = object_name) THEN
        RETURN;
    END IF;
    IF roar.on_citus_worker() THEN
        RAISE EXCEPTION 'unknown object "%"', object_name
            USING ERRCODE = 'foreign_key_violation',
                  HINT = 'on a Citus cluster register objects before knowledge about them: '
                         'INSERT INTO roar.object (name) VALUES (...); roar import, the API and roar.merge_* do it';
    END IF;
    INSERT INTO roar.object (name) VALUES (object_name) ON CONFLICT (name) DO NOTHING;
END
$$;

CREATE OR REPLACE FUNCTION roar.guard_action_update() RETURNS trigger
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    used text;
BEGIN
    IF roar.on_citus_worker() THEN
        RETURN NEW;  -- the coordinator's copy of the row checks every shard; a worker's copy could not
    END IF;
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
CREATE FUNCTION roar.ensure_feature(feature_name text, feature_kind text) RETURNS void
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    IF EXISTS (SELECT 1 FROM roar.feature WHERE name = feature_name) THEN
        RETURN;
    END IF;
    IF roar.on_citus_worker() THEN
        RAISE EXCEPTION 'unknown feature "%"', feature_name
            USING ERRCODE = 'foreign_key_violation',
                  HINT = 'on a Citus cluster register features before values of them: '
                         'INSERT INTO roar.feature (name, kind) VALUES (...); roar import, the API and '
                         'roar.merge_object_feature do it';
    END IF;
    INSERT INTO roar.feature (name, kind) VALUES (feature_name, feature_kind) ON CONFLICT (name) DO NOTHING;
END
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
$$;
"""

# per table, the pending outbox entries counted once, not by a subquery per refit_job row: under Citus the outbox
# is distributed, and a subquery correlated with the coordinator's refit_job is not planned
FRESHNESS = r"""
CREATE OR REPLACE VIEW roar.freshness AS
SELECT j.table_name, coalesce(p.pending, 0) AS pending_changes, p.oldest AS oldest_pending, j.last_run,
       r.learner AS last_learner, r.finished_at AS last_finished_at, j.worker AS claimed_by, j.heartbeat_at
  FROM roar.refit_job j
  LEFT JOIN roar.model_run r ON r.id = j.last_run
  LEFT JOIN (SELECT table_name, count(*) AS pending, min(created_at) AS oldest FROM roar.change
              WHERE processed_run IS NULL GROUP BY table_name) p ON p.table_name = j.table_name;
"""

PREVIOUS_FRESHNESS = r"""
CREATE OR REPLACE VIEW roar.freshness AS
SELECT j.table_name,
       (SELECT count(*) FROM roar.change c WHERE c.table_name = j.table_name AND c.processed_run IS NULL)
           AS pending_changes,
       (SELECT min(c.created_at) FROM roar.change c WHERE c.table_name = j.table_name AND c.processed_run IS NULL)
           AS oldest_pending,
       j.last_run, r.learner AS last_learner, r.finished_at AS last_finished_at, j.worker AS claimed_by,
       j.heartbeat_at
  FROM roar.refit_job j LEFT JOIN roar.model_run r ON r.id = j.last_run;
"""

# the watched tables' filler, as 0009 left it, but with ROAR's last values read before its updates
FILLER = r"""
CREATE OR REPLACE FUNCTION roar.fill_watched(target regclass, predictions jsonb) RETURNS bigint
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'public', 'pg_temp'
    AS $_$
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
    -- ROAR's last values of the cells about to be written, read before the updates: under Citus an UPDATE that
    -- reads a Citus table (roar.cell_prediction) may not call a STABLE function (to_jsonb) on the updated columns
    DROP TABLE IF EXISTS pg_temp.roar_filled_before;
    CREATE TEMP TABLE roar_filled_before ON COMMIT DROP AS
    SELECT c.row_key, c.column_name, c.value FROM roar.cell_prediction c
      JOIN jsonb_to_recordset(predictions) AS p(row_key jsonb, column_name text) ON c.row_key = p.row_key
       AND c.column_name = p.column_name
     WHERE c.table_name = watched.table_name;
    ANALYZE roar_filled_before;
    FOREACH col IN ARRAY watched.value_columns LOOP
        SELECT format_type(a.atttypid, a.atttypmod) INTO kind FROM pg_attribute a
        WHERE a.attrelid = target AND a.attname = col;
        EXECUTE format(
            'UPDATE %s t SET %I = (p.value #>> ''{}'')::%s '
            'FROM jsonb_to_recordset($1) AS p(row_key jsonb, column_name text, value jsonb) '
            'WHERE p.column_name = %L AND %s AND (t.%I IS NULL OR EXISTS (SELECT 1 FROM roar_filled_before c '
            'WHERE c.row_key = p.row_key AND c.column_name = p.column_name AND c.value = to_jsonb(t.%I)))',
            target, col, kind, col, match, col, col) USING predictions;
        GET DIAGNOSTICS n = ROW_COUNT;
        written := written + n;
    END LOOP;
    DROP TABLE roar_filled_before;
    RETURN written;
END
$_$;
"""

# the merges as migration 0007 left them, but for the time of an update: the proposed row's, where now() was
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
$$;
"""

# the importer's predicates, written as the merges write: in a transaction, the workers' copies of what one role
# modified cannot be touched by another role afterwards ("modified in this transaction by a different user"), and
# the merges write roar.object as roar_bulk_writer
PREDICATES = r"""
CREATE FUNCTION roar.merge_predicates(names text[], actions text[], roles text[], remap boolean DEFAULT true)
RETURNS bigint
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    written bigint;
BEGIN
    IF remap THEN
        INSERT INTO roar.predicate (name, action, role)
        SELECT DISTINCT btrim(u.n), u.a, u.r FROM unnest(names, actions, roles) AS u (n, a, r) WHERE u.n IS NOT NULL
        ON CONFLICT (name) DO UPDATE SET action = EXCLUDED.action, role = EXCLUDED.role;
    ELSE
        INSERT INTO roar.predicate (name, action, role)
        SELECT DISTINCT btrim(u.n), u.a, u.r FROM unnest(names, actions, roles) AS u (n, a, r) WHERE u.n IS NOT NULL
        ON CONFLICT DO NOTHING;
    END IF;
    GET DIAGNOSTICS written = ROW_COUNT;
    RETURN written;
END
$$;
COMMENT ON FUNCTION roar.merge_predicates(text[], text[], text[], boolean) IS
    'Register planning predicates (name -> action, role) as the merges write; with remap, an existing name is '
    'mapped anew, without, a name or cell already mapped is left as it is.';
REVOKE ALL ON FUNCTION roar.merge_predicates(text[], text[], text[], boolean) FROM PUBLIC;
GRANT EXECUTE ON FUNCTION roar.merge_predicates(text[], text[], text[], boolean) TO roar_client;
"""

# what 0016 replaced, for the downgrade (0007's and 0012's definitions)
PREVIOUS = r"""
CREATE OR REPLACE FUNCTION roar.record_change() RETURNS trigger
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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

CREATE OR REPLACE FUNCTION roar.ensure_object(object_name text) RETURNS void
    LANGUAGE sql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
    INSERT INTO roar.object (name) VALUES (object_name) ON CONFLICT (name) DO NOTHING;
$$;

CREATE OR REPLACE FUNCTION roar.guard_action_update() RETURNS trigger
    LANGUAGE plpgsql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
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

CREATE OR REPLACE FUNCTION roar.register_objects(names text[]) RETURNS void
    LANGUAGE sql
    SET search_path TO 'pg_catalog', 'pg_temp'
    AS $$
    INSERT INTO roar.object (name)
    SELECT n FROM unnest(names) AS n WHERE NOT EXISTS (SELECT 1 FROM roar.object o WHERE o.name = n)
    ON CONFLICT (name) DO NOTHING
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
DROP FUNCTION roar.ensure_feature(text, text);
DROP FUNCTION roar.citus_shard_of(oid);
DROP FUNCTION roar.on_citus_worker();
ALTER TABLE roar.change DROP CONSTRAINT change_pkey;
ALTER TABLE roar.change ADD PRIMARY KEY (id);
ALTER TABLE roar.change DROP COLUMN object;
ALTER TABLE roar.affordance_column_factor REPLICA IDENTITY DEFAULT;
ALTER TABLE roar.role_category REPLICA IDENTITY DEFAULT;
"""

PREVIOUS_FILLER = r"""
CREATE OR REPLACE FUNCTION roar.fill_watched(target regclass, predictions jsonb) RETURNS bigint
    LANGUAGE plpgsql SECURITY DEFINER
    SET search_path TO 'pg_catalog', 'public', 'pg_temp'
    AS $_$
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
$_$;
"""

PREVIOUS_MERGES = r"""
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


# the taxonomy's and the feature kinds' triggers (migrations 0015 and 0014): the rules of the knowledge's outbox
# trigger and of roar.guard_action_update
NORMALIZE_CATEGORY = r"""
CREATE OR REPLACE FUNCTION roar.normalize_category() RETURNS trigger LANGUAGE plpgsql
SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    -- the table, not the shard the trigger fires on under Citus (object_category_102040): its suffix off
    logical text := regexp_replace(TG_TABLE_NAME, '_[0-9]+$', '');
BEGIN
    IF logical = 'object_category' THEN
        NEW.object := roar.normalize_name(NEW.object, 'object');
        PERFORM roar.ensure_object(NEW.object);
        NEW.category := roar.normalize_name(NEW.category, 'category');
    ELSIF logical = 'category_parent' THEN
        NEW.category := roar.normalize_name(NEW.category, 'category');
        NEW.parent := roar.normalize_name(NEW.parent, 'category');
    ELSE
        NEW.action := roar.normalize_name(NEW.action, 'action');
        NEW.role := roar.clean_name(NEW.role);
        NEW.category := roar.normalize_name(NEW.category, 'category');
    END IF;
    RETURN NEW;
END
$$;
"""
PREVIOUS_NORMALIZE_CATEGORY = r"""
CREATE OR REPLACE FUNCTION roar.normalize_category() RETURNS trigger LANGUAGE plpgsql
SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    IF TG_TABLE_NAME = 'object_category' THEN
        NEW.object := roar.normalize_name(NEW.object, 'object');
        PERFORM roar.ensure_object(NEW.object);
        NEW.category := roar.normalize_name(NEW.category, 'category');
    ELSIF TG_TABLE_NAME = 'category_parent' THEN
        NEW.category := roar.normalize_name(NEW.category, 'category');
        NEW.parent := roar.normalize_name(NEW.parent, 'category');
    ELSE
        NEW.action := roar.normalize_name(NEW.action, 'action');
        NEW.role := roar.clean_name(NEW.role);
        NEW.category := roar.normalize_name(NEW.category, 'category');
    END IF;
    RETURN NEW;
END
$$;
"""
TAXONOMY = NORMALIZE_CATEGORY + r"""
CREATE OR REPLACE FUNCTION roar.categories_changed() RETURNS trigger LANGUAGE plpgsql SECURITY DEFINER
SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    -- under Citus this fires on a shard (of roar.object_category, or a node's copy of a reference table): there it
    -- may not write the distributed outbox nor NOTIFY (see roar.record_change); the relation tables then learn the
    -- new categories at their next refit (docs/scaling.md)
    IF roar.citus_shard_of(TG_RELID) IS NOT NULL THEN
        RETURN NULL;
    END IF;
    -- the relation learners take the category closure as side features: both tables learn again
    INSERT INTO roar.change (table_name, op, keys)
    SELECT t, 'UPDATE', jsonb_build_object('categories', TG_TABLE_NAME)
    FROM unnest(ARRAY['roar.action_object', 'roar.interaction']) AS t;
    PERFORM pg_notify('roar_change', 'roar.action_object');
    PERFORM pg_notify('roar_change', 'roar.interaction');
    RETURN NULL;
END
$$;

CREATE OR REPLACE FUNCTION roar.guard_feature_update() RETURNS trigger
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    used bigint;
BEGIN
    IF NEW.kind IS NOT DISTINCT FROM OLD.kind THEN
        RETURN NEW;
    END IF;
    IF roar.on_citus_worker() THEN
        RETURN NEW;  -- the coordinator's copy of the row checks every shard; a worker's copy could not
    END IF;
    SELECT count(*) INTO used FROM roar.object_feature
    WHERE feature = OLD.name AND source <> 'predicted'
      AND CASE OLD.kind WHEN 'boolean' THEN relation IS NOT NULL ELSE value IS NOT NULL END;
    IF used > 0 THEN
        RAISE EXCEPTION 'feature "%" keeps kind %: % stored observation(s) use it', OLD.name, OLD.kind, used
            USING ERRCODE = 'foreign_key_violation',
                  HINT = format('delete those rows first: DELETE FROM roar.object_feature WHERE feature = %L '
                                'AND source <> ''predicted''', OLD.name);
    END IF;
    DELETE FROM roar.object_feature WHERE feature = OLD.name AND source = 'predicted';
    RETURN NEW;
END
$$;
"""
# what TAXONOMY replaced, for the downgrade: the same functions without their Citus lines
PREVIOUS_TAXONOMY = (
    TAXONOMY.replace(NORMALIZE_CATEGORY, PREVIOUS_NORMALIZE_CATEGORY).replace(
        """    -- under Citus this fires on a shard (of roar.object_category, or a node's copy of a reference table): there it
    -- may not write the distributed outbox nor NOTIFY (see roar.record_change); the relation tables then learn the
    -- new categories at their next refit (docs/scaling.md)
    IF roar.citus_shard_of(TG_RELID) IS NOT NULL THEN
        RETURN NULL;
    END IF;
""",
        "",
    ).replace(
        """    IF roar.on_citus_worker() THEN
        RETURN NEW;  -- the coordinator's copy of the row checks every shard; a worker's copy could not
    END IF;
""",
        "",
    )
)


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _primary_keys(columns: str) -> str:
    return "".join(
        f"ALTER TABLE roar.{t} DROP CONSTRAINT {t}_pkey; ALTER TABLE roar.{t} ADD PRIMARY KEY ({columns});"
        for t in KNOWLEDGE
    )


def _as_filler(sql: str) -> None:
    """Replace roar_filler's functions as roar_filler, which may create in roar only meanwhile (0009)."""
    _execute(f"GRANT roar_filler TO CURRENT_USER; SET LOCAL ROLE roar_owner; GRANT CREATE ON SCHEMA roar TO roar_filler; "
             f"SET LOCAL ROLE roar_filler; {sql} SET LOCAL ROLE roar_owner; REVOKE CREATE ON SCHEMA roar FROM roar_filler; "
             "RESET ROLE; REVOKE roar_filler FROM CURRENT_USER;")  # fmt: skip


def upgrade() -> None:
    _execute(f"SET LOCAL ROLE roar_owner; {_primary_keys('object, id')} {HELPERS} {OUTBOX} {OBJECTS_AND_ACTIONS} "
             f"{FRESHNESS} {TAXONOMY} RESET ROLE;")  # fmt: skip
    _execute("DO $$ BEGIN EXECUTE format('GRANT TEMPORARY ON DATABASE %I TO roar_filler', current_database()); END $$;")
    _as_filler(FILLER)
    # INSERT on roar.action only for Citus's lock: a write to roar.predicate locks the copies of the reference table
    # its foreign key names, and taking that lock needs a write right on it (the merges never write actions)
    _execute("SET LOCAL ROLE roar_owner; GRANT SELECT, INSERT, UPDATE ON roar.predicate TO roar_bulk_writer; "
             "GRANT INSERT ON roar.action TO roar_bulk_writer; RESET ROLE;")  # fmt: skip
    _execute(f"GRANT roar_bulk_writer TO CURRENT_USER; SET LOCAL ROLE roar_bulk_writer; {MERGES} {PREDICATES} "
             "RESET ROLE; REVOKE roar_bulk_writer FROM CURRENT_USER;")  # fmt: skip


def downgrade() -> None:
    _execute(f"GRANT roar_bulk_writer TO CURRENT_USER; SET LOCAL ROLE roar_bulk_writer; {PREVIOUS_MERGES} "
             "DROP FUNCTION roar.merge_predicates(text[], text[], text[], boolean); RESET ROLE; "
             "REVOKE roar_bulk_writer FROM CURRENT_USER;")  # fmt: skip
    _execute("SET LOCAL ROLE roar_owner; REVOKE SELECT, INSERT, UPDATE ON roar.predicate FROM roar_bulk_writer; "
             "REVOKE INSERT ON roar.action FROM roar_bulk_writer; RESET ROLE;")  # fmt: skip
    _as_filler(PREVIOUS_FILLER)
    _execute(f"SET LOCAL ROLE roar_owner; {PREVIOUS_TAXONOMY} {PREVIOUS_FRESHNESS} {PREVIOUS} {_primary_keys('id')} "
             "RESET ROLE;")  # fmt: skip
