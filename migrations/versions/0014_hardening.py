"""Hardening: names, feature kinds, the execution log and watched columns, as an attack found them (issue 23).

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-19

* **Names** (``roar.clean_name``, the one rule every trigger, merge, import
  and the API's spelling cache use): NFKC normalisation, then the existing
  cleaning, so ``café`` in NFC and NFD is one object and fullwidth ``ＣＵＴ``
  is ``cut``; control, format and default-ignorable characters (U+200B,
  U+FEFF, U+00AD, U+2060, variation selectors, Hangul fillers ...) are
  removed, and Unicode's line and paragraph separators (U+0085, U+2028 ...)
  are spaces. A name left empty is refused like a blank one. Stored names the
  new rule spells differently are renamed, with all their rows, where that
  merges nothing; a name that would merge into another, or vanish, is kept
  as it is and named in a warning.
* **Feature kinds** (``roar.guard_feature_update``): a feature keeps its kind
  while observations of that kind use it, as actions keep their roles;
  predictions of the old kind go with the change.
* **The execution log** (``roar.record_execution_step``): clients no longer
  INSERT into ``roar.execution_step``. The function writes the step's
  observations through the merge functions and its log row in one call, and
  the row counts the observations it wrote: a client can no longer claim
  observations that no execution wrote. It runs as ``roar_bulk_writer``.
* **Watched columns** (``roar.unfillable_columns``): ``roar.watch`` refuses
  value columns the learner cannot fill (arrays, json, jsonb, composite
  values, and domains over them), naming them; with no ``value_columns``
  given it watches the others and says which it left out. Values the learner
  cannot use (NaN, infinities, numbers beyond double precision) are data, not
  a column's type: the worker skips such cells and reports them per column.
"""

from __future__ import annotations

from alembic import op

revision = "0014"
down_revision = "0013"
branch_labels = None
depends_on = None

# Cc and Cf (Unicode 14, the whitespace among them excepted) and Default_Ignorable_Code_Point, generated with
# unicodedata; PostgreSQL text cannot hold U+0000 anyway
INVISIBLE = (
    r"\u0001-\u0008\u000e-\u001f\u007f-\u0084\u0086-\u009f\u00ad\u034f\u0600-\u0605\u061c\u06dd\u070f"
    r"\u0890-\u0891\u08e2\u115f-\u1160\u17b4-\u17b5\u180b-\u180f\u200b-\u200f\u202a-\u202e\u2060-\u206f\u3164"
    r"\ufe00-\ufe0f\ufeff\uffa0\ufff0-\ufffb\U000110bd\U000110cd\U00013430-\U00013438\U0001bca0-\U0001bca3"
    r"\U0001d173-\U0001d17a\U000e0000-\U000e0fff"
)
# Unicode White_Space: what separates words in a name (NFKC maps most of them to U+0020, not these)
WHITESPACE = r"\s\u0085\u00a0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000"

NAMES = rf"""
-- whitespace to spaces, invisible characters out, NFKC, lower case, runs of spaces to one, NFKC again (what
-- removing an invisible character joined may compose), trimmed; NULL when nothing is left
CREATE OR REPLACE FUNCTION roar.clean_name(raw text) RETURNS text
LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT nullif(btrim(normalize(regexp_replace(lower(normalize(
        regexp_replace(regexp_replace(raw, '[{WHITESPACE}]', ' ', 'g'), '[{INVISIBLE}]', '', 'g'), NFKC)),
        '[{WHITESPACE}]+', ' ', 'g'), NFKC)), '')
$$;
"""

# Stored names spelled differently by the new rule are renamed where that merges nothing. Every write of a
# knowledge row re-cleans all its names (and registers them), so a cascade from the registries would move a
# row's other names as well, into names another row may hold: the rows are moved here with their row
# triggers off, each name column by the map, the registries' rows copied and the old ones dropped (the
# foreign keys still hold throughout), and the outbox is told so that the next refits learn under the new
# names. A rename that would merge two names, or leave none, is the owner's decision: those stay, named.
LEGACY_NAMES = """
DO $$
DECLARE
    left_alone text;
    uses constant text[][] := ARRAY[['action_object', 'object', 'object'], ['interaction', 'object', 'object'],
                                    ['interaction', 'other_object', 'object'], ['object_feature', 'object', 'object'],
                                    ['action_object', 'action', 'action'], ['interaction', 'action', 'action'],
                                    ['predicate', 'action', 'action'], ['object_feature', 'feature', 'feature']];
    moved constant text[] := ARRAY['action_object', 'interaction', 'object_feature', 'predicate'];
    i integer;
    t text;
BEGIN
    -- the registries' CHECK (name = roar.clean_name(name)) lets the planner prove, from the rule now replaced,
    -- that no row spells its name otherwise: the scans below would be skipped as empty
    SET LOCAL constraint_exclusion = off;
    CREATE TEMP TABLE roar_legacy_name ON COMMIT DROP AS
    WITH registered AS (SELECT 'object' AS registry, name FROM roar.object
                        UNION ALL SELECT 'action', name FROM roar.action
                        UNION ALL SELECT 'feature', name FROM roar.feature)
    SELECT registry, name, roar.clean_name(name) AS clean FROM registered
    WHERE name IS DISTINCT FROM roar.clean_name(name);
    IF NOT EXISTS (SELECT 1 FROM roar_legacy_name) THEN
        RETURN;
    END IF;
    ALTER TABLE roar_legacy_name ADD COLUMN kept boolean;
    UPDATE roar_legacy_name l SET kept = l.clean IS NULL
        OR EXISTS (SELECT 1 FROM roar.object WHERE l.registry = 'object' AND name = l.clean)
        OR EXISTS (SELECT 1 FROM roar.action WHERE l.registry = 'action' AND name = l.clean)
        OR EXISTS (SELECT 1 FROM roar.feature WHERE l.registry = 'feature' AND name = l.clean)
        OR EXISTS (SELECT 1 FROM roar_legacy_name o WHERE o.registry = l.registry AND o.clean = l.clean
                   AND o.name <> l.name);
    FOREACH t IN ARRAY ARRAY['object', 'action', 'feature'] LOOP
        EXECUTE format('INSERT INTO roar.%1$I SELECT (jsonb_populate_record(NULL::roar.%1$I, '
                       'to_jsonb(r) || jsonb_build_object(''name'', l.clean))).* FROM roar.%1$I r '
                       'JOIN roar_legacy_name l ON l.registry = %1$L AND l.name = r.name AND NOT l.kept', t);
    END LOOP;
    FOREACH t IN ARRAY moved LOOP
        EXECUTE format('ALTER TABLE roar.%I DISABLE TRIGGER USER', t);
    END LOOP;
    FOR i IN 1 .. array_length(uses, 1) LOOP
        EXECUTE format('UPDATE roar.%1$I t SET %2$I = l.clean FROM roar_legacy_name l '
                       'WHERE l.registry = %3$L AND NOT l.kept AND t.%2$I = l.name', uses[i][1], uses[i][2], uses[i][3]);
    END LOOP;
    FOREACH t IN ARRAY moved LOOP
        EXECUTE format('ALTER TABLE roar.%I ENABLE TRIGGER USER', t);
    END LOOP;
    FOREACH t IN ARRAY ARRAY['object', 'action', 'feature'] LOOP
        EXECUTE format('DELETE FROM roar.%1$I r USING roar_legacy_name l '
                       'WHERE l.registry = %1$L AND l.name = r.name AND NOT l.kept', t);
    END LOOP;
    INSERT INTO roar.change (table_name, op, keys)
    SELECT 'roar.' || x, 'UPDATE', '{}' FROM unnest(ARRAY['action_object', 'interaction', 'object_feature']) x;
    SELECT string_agg(format('%s %L', l.registry, l.name), ', ') INTO left_alone FROM roar_legacy_name l WHERE l.kept;
    IF left_alone IS NOT NULL THEN
        RAISE WARNING 'names the new cleaning (roar.clean_name) spells as another stored name, or as nothing, '
                      'were kept as they are: %', left_alone
            USING HINT = 'move their rows to the name they should have, then delete them';
    END IF;
    IF EXISTS (SELECT 1 FROM roar.action a, unnest(a.roles || a.effects) x WHERE x IS DISTINCT FROM roar.clean_name(x))
    THEN
        RAISE WARNING 'some roles or effects of roar.action are spelled differently by the new cleaning: '
                      'SELECT name, roles, effects FROM roar.action';
    END IF;
END
$$;
"""

FEATURE_KIND = """
-- A feature's kind changes only while no observation uses the old one (the next refit dropped them silently,
-- and the feature then held both kinds); its predictions and requests of the old kind go with the change.
CREATE FUNCTION roar.guard_feature_update() RETURNS trigger
LANGUAGE plpgsql SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    used bigint;
BEGIN
    IF NEW.kind IS NOT DISTINCT FROM OLD.kind THEN
        RETURN NEW;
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
CREATE TRIGGER feature_keeps_what_is_used BEFORE UPDATE OF kind ON roar.feature
    FOR EACH ROW EXECUTE FUNCTION roar.guard_feature_update();
"""

EXECUTION_GRANTS = """
REVOKE INSERT ON roar.execution_step FROM roar_client;
GRANT SELECT, INSERT ON roar.execution_step TO roar_bulk_writer;  -- SELECT: its ON CONFLICT reads the key
"""

# Owned by roar_bulk_writer, like the merge functions it calls: the one way into the log, and the count it
# stores is the number of observations it has just written. Who observed is the log's rule: the simulator
# for interactions, an executor for affordances.
RECORD_STEP = """
CREATE FUNCTION roar.record_execution_step(execution uuid, task text, step integer, action text, expected text,
                                           observed text, deviated boolean, knowledge text DEFAULT NULL,
                                           observations jsonb DEFAULT NULL) RETURNS boolean
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    n integer := CASE WHEN jsonb_typeof(observations) = 'array' THEN jsonb_array_length(observations) ELSE 0 END;
    known constant text[] := ARRAY['action', 'role', 'object', 'other_object', 'relation', 'effect', 'confidence'];
    bad record;
    logged integer;
BEGIN
    IF observations IS NOT NULL AND jsonb_typeof(observations) <> 'array' THEN
        RAISE EXCEPTION 'a step''s observations are a JSON array of objects' USING ERRCODE = 'invalid_parameter_value';
    END IF;
    IF (knowledge IS NULL) <> (n = 0) THEN
        RAISE EXCEPTION 'a step names its knowledge table exactly when it has observations'
            USING ERRCODE = 'check_violation';
    END IF;
    IF knowledge = 'roar.interaction' THEN
        -- the keys beyond the table's columns are the trial's numeric measurements (its details)
        SELECT e.key, e.value INTO bad FROM jsonb_array_elements(observations) o(r), jsonb_each(o.r) e
        WHERE NOT e.key = ANY (known) AND jsonb_typeof(e.value) NOT IN ('number', 'null') LIMIT 1;
        IF FOUND THEN
            RAISE EXCEPTION '%', roar.problem_message('not_detail', ARRAY[bad.key, bad.value #>> '{}'])
                USING ERRCODE = 'check_violation';
        END IF;
        PERFORM roar.merge_interaction(
            array_agg(x.action ORDER BY i), array_agg(x.object ORDER BY i), array_agg(x.other_object ORDER BY i),
            array_agg(x.effect ORDER BY i), array_agg(x.confidence ORDER BY i), array_agg('sim'::text ORDER BY i),
            array_agg((SELECT jsonb_object_agg(e.key, to_jsonb((e.value #>> '{}')::float8)) FROM jsonb_each(o.r) e
                       WHERE NOT e.key = ANY (known) AND e.value <> 'null') ORDER BY i))
        FROM jsonb_array_elements(observations) WITH ORDINALITY AS o(r, i),
             jsonb_to_record(o.r) AS x(action text, object text, other_object text, effect text, confidence real);
    ELSIF knowledge = 'roar.action_object' THEN
        PERFORM roar.merge_action_object(
            array_agg(x.action ORDER BY i), array_agg(x.role ORDER BY i), array_agg(x.object ORDER BY i),
            array_agg(x.relation ORDER BY i), array_agg(x.confidence ORDER BY i), array_agg('observed'::text ORDER BY i))
        FROM jsonb_array_elements(observations) WITH ORDINALITY AS o(r, i),
             jsonb_to_record(o.r) AS x(action text, role text, object text, relation boolean, confidence real);
    ELSIF knowledge IS NOT NULL THEN
        RAISE EXCEPTION 'an executed step observes roar.interaction or roar.action_object, not %', knowledge
            USING ERRCODE = 'invalid_parameter_value';
    END IF;
    -- another client may have logged this execution's step first: the observations still count, the row is theirs
    INSERT INTO roar.execution_step (execution, task, step, action, expected, observed, deviated, table_name,
                                     observations)
    VALUES (execution, task, step, action, expected, observed, deviated, knowledge, n)
    ON CONFLICT ON CONSTRAINT execution_step_once DO NOTHING;
    GET DIAGNOSTICS logged = ROW_COUNT;
    RETURN logged = 1;
END
$$;
REVOKE ALL ON FUNCTION roar.record_execution_step(uuid, text, integer, text, text, text, boolean, text, jsonb)
    FROM PUBLIC;
GRANT EXECUTE ON FUNCTION roar.record_execution_step(uuid, text, integer, text, text, text, boolean, text, jsonb)
    TO roar_client;
"""

UNFILLABLE = """
-- Value columns the learner cannot fill, with their types: it fills booleans, numbers, and single values of
-- other types it can compare (text, dates, enums ...), not arrays, json, jsonb or composite values (domains
-- are judged by the type they are based on)
CREATE FUNCTION roar.unfillable_columns(target regclass, columns text[]) RETURNS TABLE (name text, type text)
LANGUAGE sql STABLE SET search_path = pg_catalog, pg_temp AS $$
    WITH RECURSIVE base (col, ord, typ) AS (
        SELECT a.attname::text, c.ord, a.atttypid FROM unnest(columns) WITH ORDINALITY AS c(col, ord)
        JOIN pg_attribute a ON a.attrelid = target AND a.attname = c.col AND a.attnum > 0 AND NOT a.attisdropped
        UNION ALL
        SELECT b.col, b.ord, t.typbasetype FROM base b JOIN pg_type t ON t.oid = b.typ AND t.typtype = 'd'
    )
    SELECT b.col, format_type(a.atttypid, a.atttypmod) FROM base b
    JOIN pg_type t ON t.oid = b.typ AND t.typtype <> 'd'
    JOIN pg_attribute a ON a.attrelid = target AND a.attname = b.col
    WHERE t.typcategory IN ('A', 'C') OR t.oid IN ('json'::regtype, 'jsonb'::regtype)
    ORDER BY b.ord
$$;

"""

REGISTER_WATCH = """
CREATE OR REPLACE FUNCTION roar.register_watch(target regclass, keys text[], vals text[]) RETURNS void
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    owner oid;
    name text;
    refused text;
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
{refuse}    IF NOT EXISTS (SELECT 1 FROM pg_index i WHERE i.indrelid = target AND i.indisunique AND i.indpred IS NULL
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
"""

REFUSE_UNFILLABLE = """    SELECT string_agg(format('%I (%s)', u.name, u.type), ', ') INTO refused FROM roar.unfillable_columns(target, vals) u;
    IF refused IS NOT NULL THEN
        RAISE EXCEPTION 'the learner cannot fill column(s) % of %: it fills booleans, numbers and single values '
                        'of other types, not arrays, json, jsonb or composite values', refused, target
            USING ERRCODE = 'datatype_mismatch',
                  HINT = format('name the columns to fill, leaving those out: SELECT roar.watch(%L, '
                                'value_columns => ARRAY[...])', target::text);
    END IF;
"""

WATCH_DEFAULT_OLD = """    IF vals IS NULL THEN
        SELECT array_agg(attname ORDER BY attnum) INTO vals FROM pg_attribute
        WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND NOT attname = ANY (keys);
    END IF;"""
WATCH_DEFAULT_NEW = """    IF vals IS NULL THEN  -- every other column the learner can fill; the rest are named
        SELECT array_agg(attname ORDER BY attnum) INTO vals FROM pg_attribute
        WHERE attrelid = target AND attnum > 0 AND NOT attisdropped AND NOT attname = ANY (keys);
        SELECT string_agg(format('%I (%s)', u.name, u.type), ', '), array_agg(u.name) INTO skipped, unfillable
        FROM roar.unfillable_columns(target, vals) u;
        IF skipped IS NOT NULL THEN
            vals := ARRAY(SELECT v FROM unnest(vals) v WHERE NOT v = ANY (unfillable));
            RAISE NOTICE 'not watching column(s) % of %: the learner cannot fill arrays, json, jsonb or composite '
                         'values', skipped, target;
        END IF;
    END IF;"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def _function_source(name: str) -> str:
    """The current CREATE statement of a roar function (one overload), as pg_get_functiondef gives it."""
    row = _query(f"SELECT pg_get_functiondef('roar.{name}'::regproc)")
    return row[0]


def _query(sql: str) -> tuple:
    row = op.get_bind().connection.driver_connection.execute(sql).fetchone()
    assert row is not None, sql
    return row


def _watch() -> str:
    """roar.watch as it is, its default value columns limited to the fillable ones."""
    source = _function_source("watch")
    assert WATCH_DEFAULT_OLD in source, "roar.watch is not the one migration 0009 made"
    source = source.replace(WATCH_DEFAULT_OLD, WATCH_DEFAULT_NEW)
    return (
        source.replace("    schema text;\n", "    schema text;\n    skipped text;\n    unfillable text[];\n", 1) + ";\n"
    )


def upgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")  # to own the function below; revoked at the end
    _as(
        "roar_owner",
        NAMES
        + LEGACY_NAMES
        + FEATURE_KIND
        + EXECUTION_GRANTS
        + UNFILLABLE
        + REGISTER_WATCH.replace("{refuse}", REFUSE_UNFILLABLE),
    )
    _as("roar_owner", _watch())
    _as("roar_bulk_writer", RECORD_STEP)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")


def downgrade() -> None:
    _as(
        "roar_owner",
        """
        DROP FUNCTION roar.record_execution_step(uuid, text, integer, text, text, text, boolean, text, jsonb);
        REVOKE SELECT, INSERT ON roar.execution_step FROM roar_bulk_writer;
        GRANT INSERT ON roar.execution_step TO roar_client;
        DROP TRIGGER feature_keeps_what_is_used ON roar.feature;
        DROP FUNCTION roar.guard_feature_update();
        CREATE OR REPLACE FUNCTION roar.clean_name(raw text) RETURNS text
        LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
            SELECT nullif(btrim(regexp_replace(lower(raw), '[\\s\\u00a0]+', ' ', 'g')), '') $$;
        """,
    )
    source = _function_source("watch")
    _as("roar_owner", source.replace(WATCH_DEFAULT_NEW, WATCH_DEFAULT_OLD).replace(
        "    skipped text;\n    unfillable text[];\n", "", 1) + ";\n")  # fmt: skip
    _as(
        "roar_owner",
        REGISTER_WATCH.replace("{refuse}", "") + "DROP FUNCTION roar.unfillable_columns(regclass, text[]);",
    )
