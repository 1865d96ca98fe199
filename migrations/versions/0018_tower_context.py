"""Towers that compose: what an executed step tells beyond its pair, kept beside the pair trial (issue 27).

Revision ID: 0018
Revises: 0017
Create Date: 2026-12-19

A pair trial releases one object onto another on the bare table; a step of a
tower releases it onto a stack. ``roar.tower_context`` keeps, per executed
step (its execution and step number: provenance, as ``roar.execution_step``
gives it), the context of the release (the tower's top, the object under
it, the height in levels), what was released or taken off, and the outcome.

``roar.record_execution_step`` is redefined:

* a stack step's observation no longer overwrites the pair trial of the same
  pair: it is written into ``roar.interaction`` only where the pair has no
  simulated row yet (it fills a gap; the pair trial, when there is one, stays);
  its context row is written always;
* the monitor's removal (``unstack``, its recovery) is a context observation
  only (knowledge ``roar.tower_context``): it is not a pair action.

Every row is validated as before (a stack effect must be one of the action's
categories), whether or not it reaches ``roar.interaction``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from alembic import op

revision = "0018"
down_revision = "0017"
branch_labels = None
depends_on = None

TABLE = """
CREATE TABLE roar.tower_context (
    id           bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    execution    uuid NOT NULL,
    step         integer NOT NULL,
    action       text NOT NULL CONSTRAINT tower_context_action_known CHECK (action IN ('stack', 'unstack')),
    object       text,
    other_object text NOT NULL,
    top          text,
    support      text,
    levels       integer NOT NULL CONSTRAINT tower_context_levels_counted CHECK (levels >= 0),
    effect       text NOT NULL,
    source       text NOT NULL DEFAULT 'sim'
                      CONSTRAINT tower_context_source_observed CHECK (source = ANY (roar.sources()) AND source <> 'predicted'),
    details      jsonb,
    created_at   timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT tower_context_once UNIQUE (execution, step),
    CONSTRAINT tower_context_of_a_step FOREIGN KEY (execution, step) REFERENCES roar.execution_step (execution, step)
        ON DELETE CASCADE,
    CONSTRAINT tower_context_unstack_effect CHECK (action <> 'unstack' OR effect IN ('lifted-off', 'disturbed')),
    CONSTRAINT tower_context_stack_has_a_top CHECK (action <> 'stack' OR (top IS NOT NULL AND object IS NOT NULL))
);
COMMENT ON TABLE roar.tower_context IS 'What an executed tower step tells beyond its pair (issue 27): the release '
    '(stack: other_object released, object the one it was perceived against) or removal (unstack: other_object '
    'taken off, object the new top), onto a tower whose top was top, over support (NULL: the table), levels high; '
    'the effect observed. Provenance: the execution and step of roar.execution_step.';
COMMENT ON COLUMN roar.tower_context.top IS 'The tower''s top before the step: the object the release was aimed at.';
COMMENT ON COLUMN roar.tower_context.support IS 'The object under the top; NULL when the top stood on the table.';
COMMENT ON COLUMN roar.tower_context.levels IS 'The tower''s height in levels before the step.';
CREATE INDEX tower_context_release ON roar.tower_context (support, top, other_object) WHERE action = 'stack';
GRANT SELECT ON roar.tower_context TO roar_client, roar_learner;
GRANT SELECT, INSERT ON roar.tower_context TO roar_bulk_writer;
ALTER TABLE roar.execution_step DROP CONSTRAINT execution_step_knowledge_table;
ALTER TABLE roar.execution_step ADD CONSTRAINT execution_step_knowledge_table
    CHECK (table_name IN ('roar.action_object', 'roar.interaction', 'roar.tower_context'));
"""

RECORD_STEP = """
CREATE OR REPLACE FUNCTION roar.record_execution_step(execution uuid, task text, step integer, action text,
                                                      expected text, observed text, deviated boolean,
                                                      knowledge text DEFAULT NULL,
                                                      observations jsonb DEFAULT NULL) RETURNS boolean
LANGUAGE plpgsql SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
DECLARE
    n integer := CASE WHEN jsonb_typeof(observations) = 'array' THEN jsonb_array_length(observations) ELSE 0 END;
    known constant text[] := ARRAY['action', 'role', 'object', 'other_object', 'relation', 'effect', 'confidence',
                                   'top', 'support', 'levels'];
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
    IF knowledge IN ('roar.interaction', 'roar.tower_context') THEN
        -- the keys beyond the table's columns are the trial's numeric measurements (its details)
        SELECT e.key, e.value INTO bad FROM jsonb_array_elements(observations) o(r), jsonb_each(o.r) e
        WHERE NOT e.key = ANY (known) AND jsonb_typeof(e.value) NOT IN ('number', 'null') LIMIT 1;
        IF FOUND THEN
            RAISE EXCEPTION '%', roar.problem_message('not_detail', ARRAY[bad.key, bad.value #>> '{}'])
                USING ERRCODE = 'check_violation';
        END IF;
    END IF;
    IF knowledge = 'roar.interaction' THEN
        -- every row is validated as the merge validates it; only a pair with no simulated row yet is written
        -- (the one row of source sim a merge would replace): an execution never overwrites a pair trial; its
        -- context goes to roar.tower_context below
        PERFORM roar.refuse_batch((
            SELECT format('row %s: %s', p.n, roar.problem_message(p.code, p.args))
            FROM roar.interaction_problems(
                ARRAY(SELECT roar.clean_name(r->>'action') FROM jsonb_array_elements(observations) r),
                ARRAY(SELECT roar.clean_name(r->>'object') FROM jsonb_array_elements(observations) r),
                ARRAY(SELECT roar.clean_name(r->>'other_object') FROM jsonb_array_elements(observations) r),
                ARRAY(SELECT roar.clean_name(r->>'effect') FROM jsonb_array_elements(observations) r),
                ARRAY(SELECT 'sim'::text FROM jsonb_array_elements(observations) r)) p
            ORDER BY p.n LIMIT 1));
        PERFORM roar.merge_interaction(
            array_agg(x.action ORDER BY i), array_agg(x.object ORDER BY i), array_agg(x.other_object ORDER BY i),
            array_agg(x.effect ORDER BY i), array_agg(x.confidence ORDER BY i), array_agg('sim'::text ORDER BY i),
            array_agg((SELECT jsonb_object_agg(e.key, to_jsonb((e.value #>> '{}')::float8)) FROM jsonb_each(o.r) e
                       WHERE NOT e.key = ANY (known) AND e.value <> 'null') ORDER BY i))
        FROM jsonb_array_elements(observations) WITH ORDINALITY AS o(r, i),
             jsonb_to_record(o.r) AS x(action text, object text, other_object text, effect text, confidence real)
        WHERE NOT EXISTS (SELECT 1 FROM roar.interaction t
                          WHERE t.action = roar.clean_name(x.action) AND t.object = roar.clean_name(x.object)
                            AND t.other_object IS NOT DISTINCT FROM roar.clean_name(x.other_object)
                            AND t.source = 'sim')
        HAVING count(*) > 0;
    ELSIF knowledge = 'roar.action_object' THEN
        PERFORM roar.merge_action_object(
            array_agg(x.action ORDER BY i), array_agg(x.role ORDER BY i), array_agg(x.object ORDER BY i),
            array_agg(x.relation ORDER BY i), array_agg(x.confidence ORDER BY i), array_agg('observed'::text ORDER BY i))
        FROM jsonb_array_elements(observations) WITH ORDINALITY AS o(r, i),
             jsonb_to_record(o.r) AS x(action text, role text, object text, relation boolean, confidence real);
    ELSIF knowledge = 'roar.tower_context' THEN
        IF EXISTS (SELECT 1 FROM jsonb_array_elements(observations) r WHERE r->>'action' IS DISTINCT FROM 'unstack') THEN
            RAISE EXCEPTION 'a step observing roar.tower_context alone is a removal: its rows have action unstack '
                            '(a release is stored as roar.interaction, its context beside it)'
                USING ERRCODE = 'check_violation';
        END IF;
    ELSIF knowledge IS NOT NULL THEN
        RAISE EXCEPTION 'an executed step observes roar.interaction, roar.action_object or roar.tower_context, not %',
            knowledge USING ERRCODE = 'invalid_parameter_value';
    END IF;
    -- another client may have logged this execution's step first: the observations still count, the row is theirs
    INSERT INTO roar.execution_step (execution, task, step, action, expected, observed, deviated, table_name,
                                     observations)
    VALUES (execution, task, step, action, expected, observed, deviated, knowledge, n)
    ON CONFLICT ON CONSTRAINT execution_step_once DO NOTHING;
    GET DIAGNOSTICS logged = ROW_COUNT;
    IF knowledge IN ('roar.interaction', 'roar.tower_context') THEN
        -- the context of the step, beside its pair: every row that says where it was done (top or action unstack)
        INSERT INTO roar.tower_context AS c (execution, step, action, object, other_object, top, support, levels,
                                             effect, details)
        SELECT record_execution_step.execution, record_execution_step.step, roar.clean_name(x.action),
               roar.clean_name(x.object), roar.clean_name(x.other_object), roar.clean_name(x.top),
               roar.clean_name(x.support), coalesce(x.levels, 0), roar.clean_name(x.effect),
               (SELECT jsonb_object_agg(e.key, to_jsonb((e.value #>> '{}')::float8)) FROM jsonb_each(o.r) e
                WHERE NOT e.key = ANY (known) AND e.value <> 'null')
        FROM jsonb_array_elements(observations) WITH ORDINALITY AS o(r, i),
             jsonb_to_record(o.r) AS x(action text, object text, other_object text, effect text, top text,
                                       support text, levels integer)
        WHERE (o.r ? 'top' OR x.action = 'unstack') AND i = 1
        ON CONFLICT ON CONSTRAINT tower_context_once DO NOTHING;
    END IF;
    RETURN logged = 1;
END
$$;
"""

DOWNGRADE = """
UPDATE roar.execution_step SET table_name = NULL, observations = 0 WHERE table_name = 'roar.tower_context';
DROP TABLE roar.tower_context;
ALTER TABLE roar.execution_step DROP CONSTRAINT execution_step_knowledge_table;
ALTER TABLE roar.execution_step ADD CONSTRAINT execution_step_knowledge_table
    CHECK (table_name IN ('roar.action_object', 'roar.interaction'));
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def _each_as(role: str, sql: str) -> None:
    """``sql``'s statements (none has a body of its own) one at a time: on a distributed schema Citus sends the
    DDL of a coordinator-local table to the workers' copies as the text it came in, and refuses a text of several
    commands ("cannot insert multiple commands into a prepared statement", issue 25)."""
    _execute(f"SET LOCAL ROLE {role};")
    for statement in (s.strip() for s in sql.split(";\n")):
        if statement:
            _execute(statement)
    _execute("RESET ROLE;")


def upgrade() -> None:
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")  # to replace the function it owns; revoked at the end
    _each_as("roar_owner", TABLE)
    _as("roar_bulk_writer", RECORD_STEP)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")


def downgrade() -> None:
    spec = importlib.util.spec_from_file_location("hardening", Path(__file__).with_name("0014_hardening.py"))
    assert spec is not None and spec.loader is not None
    hardening = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hardening)
    before = hardening.RECORD_STEP
    _execute("GRANT roar_bulk_writer TO CURRENT_USER;")
    _as("roar_bulk_writer", before.split("REVOKE ALL", 1)[0].replace("CREATE FUNCTION", "CREATE OR REPLACE FUNCTION"))
    _each_as("roar_owner", DOWNGRADE)
    _execute("REVOKE roar_bulk_writer FROM CURRENT_USER;")
