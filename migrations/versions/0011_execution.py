"""Learning from execution: a log of executed plan steps, what was expected, what was observed.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-16

ROAR learns from its own use: a monitored executor (the tower builder in the
simulator, the salad monitor) stores what it observed while executing a plan
as ordinary observations (``roar.interaction`` with source ``sim``,
``roar.action_object`` with source ``observed``), which the learning loop
picks up like any other. ``roar.execution_step`` records each executed step
beside them: the plan's step, the effect or fact it relied on, what was
observed, whether the monitor judged that a deviation (and so re-planned) and
how many observations it wrote into which table.
That is how ``roar status`` tells how many observations came from execution,
and a SQL user can read every monitored run step by step.

A knowledge row keeps one observation per cell and source, so a later trial
of the same pair replaces the row an execution wrote; the log keeps the
execution's account. Clients write the log (``roar_client``: SELECT, INSERT);
the learner gets no right on it.
"""

from __future__ import annotations

from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None

UPGRADE = """
SET LOCAL ROLE roar_owner;

CREATE TABLE roar.execution_step (
    id           bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    execution    uuid NOT NULL,
    task         text NOT NULL CONSTRAINT execution_step_task_named CHECK (btrim(task) <> ''),
    step         integer NOT NULL CONSTRAINT execution_step_counts_from_one CHECK (step >= 1),
    action       text NOT NULL CONSTRAINT execution_step_action_named CHECK (btrim(action) <> ''),
    expected     text,
    observed     text NOT NULL,
    deviated     boolean NOT NULL,
    table_name   text CONSTRAINT execution_step_knowledge_table
                      CHECK (table_name IN ('roar.action_object', 'roar.interaction')),
    observations integer NOT NULL DEFAULT 0 CONSTRAINT execution_step_observations_counted CHECK (observations >= 0),
    created_at   timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT execution_step_once UNIQUE (execution, step),
    CONSTRAINT execution_step_observations_have_a_table CHECK ((observations = 0) = (table_name IS NULL))
);
COMMENT ON TABLE roar.execution_step IS 'Executed plan steps: the step, what the plan expected, what was observed, '
    'whether it deviated, and how many observations it wrote into which knowledge table (learning from use).';
COMMENT ON COLUMN roar.execution_step.execution IS 'One execution of a plan: its steps share this id.';
COMMENT ON COLUMN roar.execution_step.action IS 'The ground step as the plan names it, e.g. insert(cup-large,ball-small).';
COMMENT ON COLUMN roar.execution_step.expected IS 'The effect or fact the plan relied on; NULL when it expected nothing.';
COMMENT ON COLUMN roar.execution_step.deviated IS 'The monitor found the observed outcome not the expected one.';
CREATE INDEX execution_step_table ON roar.execution_step (table_name) WHERE observations > 0;
GRANT SELECT, INSERT ON roar.execution_step TO roar_client;

RESET ROLE;
"""

DOWNGRADE = """
SET LOCAL ROLE roar_owner;
DROP TABLE roar.execution_step;
RESET ROLE;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
