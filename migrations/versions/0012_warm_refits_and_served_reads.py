"""Warm refits and served reads at 100,000 objects: in-place prediction updates unvalidated, knots uncompressed.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-15

A refit rewrites the confidence (and sometimes the value) of every stored
prediction whose answer moved. Each such UPDATE ran the table's BEFORE ROW
validation: names normalised, the relational rules checked through
``roar.<table>_problems``, the provenance decided, the object registered.
Measured on 60,000 predicted rows of ``roar.action_object``: 12.0 s with the
validation, 2.9 s without it; at 100,000 objects × 1,000 action-roles that
was most of a warm refit's 70 s.

None of it can change the outcome of such an update: the cell's key columns
are the ones the row already has (validated when it was inserted), the row
stays ``predicted`` with a ``model_run`` (what the learner is allowed to
write), and ranges, finiteness and foreign keys are table constraints that
hold for every write. So the validation trigger is split:

* ``<table>_validate`` (BEFORE INSERT) as before;
* ``<table>_validate_update`` (BEFORE UPDATE) with the same function, and a
  WHEN clause that leaves out exactly one case: ``roar_learner`` updating a
  predicted row in place (same keys, still predicted, a model_run given).

Any other update -- a client's correction, a key change, the learner turning
a row into an observation or dropping its model_run -- is validated as
before. A login that is only a *member* of ``roar_learner`` (an external
deployment's own role) is not ``current_user = 'roar_learner'`` and keeps
the full validation: correct, only slower. The worker sets ``updated_at``
itself in these updates, which the trigger used to do.

And the served model's calibration knots (``roar.affordance_model.knots_x``,
``knots_y``: about 130 doubles each) are stored PLAIN. PostgreSQL had
compressed one of them, and ``roar.affordance_served`` reads the knots
several times per cell, so every read decompressed it again: 8.0 ms for the
1,000 cells of one object, 3.8 ms with the knots stored plain (measured on
100,000 objects, best of 30). A model row is rewritten by every refit, so the
new storage applies from the next one.

And ``roar.clean_name`` trims after collapsing whitespace, a no-break space
included: it trimmed spaces only, so ``E'kiwi\t'`` became ``'kiwi '`` and a
second cleaning changed it again (a raw foreign-key error on write, a 404
for ``?object=banana%09``). Names stored so far have no surrounding
whitespace of any kind (the old rule removed spaces, the registries' CHECKs
refused the rest), so they clean to themselves under the new rule too.
"""

from __future__ import annotations

from alembic import op

revision = "0012"
down_revision = "0011"
branch_labels = None
depends_on = None

KEYS = {
    "action_object": ("action", "role", "object"),
    "object_feature": ("object", "feature"),
    "interaction": ("action", "object", "other_object"),
}


def _split(table: str) -> str:
    same_keys = " AND ".join(f"NEW.{k} IS NOT DISTINCT FROM OLD.{k}" for k in KEYS[table])
    return f"""
DROP TRIGGER {table}_validate ON roar.{table};
CREATE TRIGGER {table}_validate BEFORE INSERT ON roar.{table}
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer') EXECUTE FUNCTION roar.validate_{table}();
CREATE TRIGGER {table}_validate_update BEFORE UPDATE ON roar.{table}
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer' AND NOT (
        current_user = 'roar_learner' AND OLD.source = 'predicted' AND NEW.source = 'predicted'
        AND NEW.model_run IS NOT NULL AND {same_keys}))
    EXECUTE FUNCTION roar.validate_{table}();
"""


def _join(table: str) -> str:
    return f"""
DROP TRIGGER {table}_validate_update ON roar.{table};
DROP TRIGGER {table}_validate ON roar.{table};
CREATE TRIGGER {table}_validate BEFORE INSERT OR UPDATE ON roar.{table}
    FOR EACH ROW WHEN (current_user <> 'roar_bulk_writer') EXECUTE FUNCTION roar.validate_{table}();
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


CLEAN_NAME = r"""
CREATE OR REPLACE FUNCTION roar.clean_name(raw text) RETURNS text
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp
    AS $$ SELECT nullif(btrim(regexp_replace(lower(raw), '[\s\u00a0]+', ' ', 'g')), '') $$;
"""
OLD_CLEAN_NAME = r"""
CREATE OR REPLACE FUNCTION roar.clean_name(raw text) RETURNS text
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp
    AS $$ SELECT nullif(regexp_replace(lower(btrim(raw)), '\s+', ' ', 'g'), '') $$;
"""
KNOTS = "ALTER TABLE roar.affordance_model ALTER COLUMN knots_x SET STORAGE {0}, ALTER COLUMN knots_y SET STORAGE {0};"


def upgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner;" + "".join(_split(t) for t in KEYS) + KNOTS.format("PLAIN") + CLEAN_NAME
             + "RESET ROLE;")  # fmt: skip


def downgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner;" + "".join(_join(t) for t in KEYS) + KNOTS.format("EXTENDED")
             + OLD_CLEAN_NAME + "RESET ROLE;")  # fmt: skip
