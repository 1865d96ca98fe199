DECLARE
    written bigint;
    a text[];
    r text[];
    o text[];
    s text[];
    unchecked boolean;
    role_before text := pg_catalog.current_setting('session_replication_role');
BEGIN
-- {writes_locked}: roar.db.table_sql.writes_locked renders the merges' first statement here
    PERFORM roar.check_batch_shape(ARRAY[cardinality(actions), cardinality(roles), cardinality(objects),
        cardinality(relations), cardinality(confidences), cardinality(sources)], sources);
    SELECT array_agg(roar.clean_name(u.a) ORDER BY u.n), array_agg(roar.clean_name(u.r) ORDER BY u.n),
           array_agg(roar.clean_name(u.o) ORDER BY u.n), array_agg(coalesce(u.s, 'observed') ORDER BY u.n)
    INTO a, r, o, s
    FROM unnest(actions, roles, objects, sources) WITH ORDINALITY AS u(a, r, o, s, n);

    IF EXISTS (SELECT 1 FROM (SELECT array_agg(g.a) AS a, array_agg(g.r) AS r, array_agg(g.o) AS o,
                                     array_agg(g.s) AS s
                              FROM (SELECT u.a, u.r, u.s, min(u.o) AS o
                                    FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.s) g) b,
                         roar.action_object_problems(b.a, b.r, b.o, b.s) p
               WHERE p.code <> 'empty' OR p.args <> ARRAY['object'])
       OR EXISTS (SELECT 1 FROM roar.blank_names(roles, 'role'))
       OR EXISTS (SELECT 1 FROM unnest(a, r, o, s) AS u(a, r, o, s) GROUP BY u.a, u.r, u.o, u.s HAVING count(*) > 1)
    THEN  -- a cell given twice: the upsert refuses it only when its first copy changed the row, so look
        PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)
              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));
    END IF;
    PERFORM roar.register_objects(ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));

    BEGIN
        IF pg_catalog.to_regclass('pg_catalog.pg_dist_partition') IS NULL AND NOT EXISTS (
               SELECT 1 FROM (SELECT DISTINCT x FROM unnest(o) AS x) d JOIN roar.action_object t ON t.object = d.x
           ) THEN  -- no cell of the batch's objects yet: one probe per object, not per row
            BEGIN
                -- the foreign keys checked for the whole batch at once (0026): each action and object it names is
                -- there, locked FOR KEY SHARE as the check row by row locks it (neither deleted nor renamed until
                -- this commits); the insert then runs as a replica's, which skips that check, the outbox's
                -- triggers being ENABLE ALWAYS. Without the right to do so, or a row missing, the check stays.
                unchecked := pg_catalog.has_parameter_privilege('session_replication_role', 'SET')
                    AND roar.referenced_rows_locked(ARRAY(SELECT DISTINCT x FROM unnest(a) AS x),
                                                    ARRAY(SELECT DISTINCT x FROM unnest(o) AS x));
                IF unchecked THEN
                    PERFORM pg_catalog.set_config('session_replication_role', 'replica', true);
                END IF;
                INSERT INTO roar.action_object (action, role, object, relation, confidence, source)
                SELECT u.a, u.r, u.o, u.rel, u.conf, u.s
                FROM unnest(a, r, o, relations, confidences, s) AS u(a, r, o, rel, conf, s)
                ORDER BY u.o, u.a, u.r, u.s;  -- in key order, as the upsert
                GET DIAGNOSTICS written = ROW_COUNT;
                IF unchecked THEN
                    PERFORM pg_catalog.set_config('session_replication_role', role_before, true);
                END IF;
                RETURN written;
            EXCEPTION WHEN unique_violation THEN
                NULL;  -- nothing of it is left: the upsert below decides
            END;
        END IF;
    INSERT INTO roar.action_object AS t (action, role, object, relation, confidence, source)
    SELECT u.a, u.r, u.o, u.rel, u.conf, u.s
    FROM unnest(a, r, o, relations, confidences, s) WITH ORDINALITY AS u(a, r, o, rel, conf, s, n)
    ORDER BY u.o, u.a, u.r, u.s  -- rows locked in key order: concurrent batches over the same cells cannot deadlock
    ON CONFLICT ON CONSTRAINT action_object_one_per_source
    DO UPDATE SET relation = EXCLUDED.relation, confidence = EXCLUDED.confidence, updated_at = EXCLUDED.updated_at
    WHERE (t.relation, t.confidence) IS DISTINCT FROM (EXCLUDED.relation, EXCLUDED.confidence);
    GET DIAGNOSTICS written = ROW_COUNT;
    EXCEPTION WHEN not_null_violation OR cardinality_violation OR foreign_key_violation THEN
        PERFORM roar.refuse_batch((
        SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
        FROM (SELECT * FROM roar.action_object_problems(a, r, o, s)
              UNION ALL SELECT * FROM roar.blank_names(roles, 'role')) p ORDER BY p.n LIMIT 1));
        RAISE;
    END;
    RETURN written;
END
