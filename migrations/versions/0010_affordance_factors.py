"""Affordances without a row per cell: the factorisation's factors in tables, any cell answered from them.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-15

At web scale (100,000 objects × 1,000 action-roles) a predicted row per cell
is 10⁸ rows. ROAR keeps materialising the cells users asked for (NULL rows),
the suggestions and the cells of the most observed objects, and stores the
fitted factorisation of roar.action_object (roar.learners.factorization)
for every other cell:

* ``roar.affordance_model`` — the one served model: its run, the offset of
  the true-vs-false score, the temperature and the isotonic map of its
  calibration;
* ``roar.affordance_object_factor`` — per object u_i and a_i;
* ``roar.affordance_column_factor`` — per (action, role) w_j and b_j;

so that the score of a cell is Δ = offset + a_i + b_j + u_i · w_j, and its
probability is the calibrated σ(Δ / T): one index lookup per side and a dot
product (an unnest; see ``_dot_product`` for why not pgvector).

``roar.affordance_stored`` is what ``roar.affordance`` was (cells with rows);
``roar.affordance_served`` is the model's answer for every known object ×
column; ``roar.affordance`` is the first, and the second where no row is.
``roar.predict_affordance(object, action, role)`` returns the model's answer
for one cell. The learner writes the three tables, clients read them.
"""

from __future__ import annotations

from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None

TABLES = """
CREATE TABLE roar.affordance_model (
    served boolean PRIMARY KEY DEFAULT true CHECK (served),
    model_run bigint NOT NULL REFERENCES roar.model_run (id),
    score_offset double precision NOT NULL,
    temperature double precision NOT NULL CHECK (temperature > 0),
    knots_x double precision[],
    knots_y double precision[],
    rank integer NOT NULL CHECK (rank > 0),
    generation text NOT NULL,
    updates integer NOT NULL,
    fitted_at timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT affordance_model_knots_pair CHECK (
        (knots_x IS NULL) = (knots_y IS NULL) AND coalesce(cardinality(knots_x) = cardinality(knots_y), true))
);
COMMENT ON TABLE roar.affordance_model IS
    'The factorisation that answers affordance cells without a row (at most one row): score offset, '
    'temperature and isotonic calibration knots; generation and updates say which fit the factor rows are of '
    '(a partial refit rewrites only the rows it changed). Written by the learner with each refit.';

CREATE TABLE roar.affordance_object_factor (
    object text PRIMARY KEY,
    factor double precision[] NOT NULL,
    bias double precision NOT NULL
);
COMMENT ON TABLE roar.affordance_object_factor IS
    'Per object: u (the factor) and a (its bias) of the served affordance model.';

CREATE TABLE roar.affordance_column_factor (
    action text NOT NULL,
    role text,
    factor double precision[] NOT NULL,
    bias double precision NOT NULL,
    CONSTRAINT affordance_column_factor_one_per_cell UNIQUE NULLS NOT DISTINCT (action, role)
);
COMMENT ON TABLE roar.affordance_column_factor IS
    'Per (action, role): w (the factor) and b (its bias) of the served affordance model.';

GRANT SELECT ON roar.affordance_model, roar.affordance_object_factor, roar.affordance_column_factor
    TO roar_client;
GRANT SELECT, INSERT, UPDATE, DELETE
    ON roar.affordance_model, roar.affordance_object_factor, roar.affordance_column_factor TO roar_learner;
"""

STORED_CELLS = """
WITH cell AS (
    SELECT action, role, object,
           avg(CASE WHEN relation THEN coalesce(confidence, 1) ELSE 1 - coalesce(confidence, 1) END)
               FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS observed_p_true,
           count(*) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL) AS n_observations,
           array_agg(DISTINCT source) FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL)
               AS observed_sources,
           (array_agg(relation ORDER BY updated_at DESC, id DESC)
               FILTER (WHERE source <> 'predicted' AND relation IS NOT NULL))[1] AS newest_observation,
           bool_or(relation) FILTER (WHERE source = 'predicted') AS predicted_relation,
           max(confidence) FILTER (WHERE source = 'predicted') AS predicted_confidence,
           max(model_run) FILTER (WHERE source = 'predicted') AS predicted_run,
           max(updated_at) AS updated_at
    FROM roar.action_object
    GROUP BY action, role, object
)
SELECT action, role, object,
       CASE WHEN observed_p_true > 0.5 THEN true
            WHEN observed_p_true < 0.5 THEN false
            WHEN observed_p_true IS NOT NULL THEN newest_observation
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
FROM cell
"""

STORED_VIEW = f"""
CREATE VIEW roar.affordance_stored AS {STORED_CELLS};
COMMENT ON VIEW roar.affordance_stored IS
    'The cells of roar.action_object that have rows: observations first, else the materialised prediction.';
GRANT SELECT ON roar.affordance_stored TO roar_client, roar_learner;
"""

# {dot} is the inner product of o.factor and c.factor (see _dot_product)
SERVED_VIEW = """
CREATE VIEW roar.affordance_served AS
WITH scored AS (
    SELECT c.action, c.role, o.object, m.model_run, m.fitted_at, m.knots_x, m.knots_y,
           (m.score_offset + o.bias + c.bias + {dot}) / m.temperature AS score
    FROM roar.affordance_model m
    CROSS JOIN roar.affordance_object_factor o
    CROSS JOIN roar.affordance_column_factor c
), topped AS (
    -- the softmax of two categories is σ(score): the predicted one's probability is σ(|score|)
    SELECT s.*, 1 / (1 + exp(-least(abs(score), 700))) AS top
    FROM scored s
), mapped AS (
    SELECT t.*, width_bucket(top, knots_x) AS bucket FROM topped t
), calibrated AS (
    -- the isotonic map of the predicted category's probability (numpy.interp of the knots), kept above 1/2
    SELECT m.*,
           CASE WHEN knots_x IS NULL THEN top
                ELSE greatest(0.5 + 1e-9, CASE
                    WHEN bucket = 0 THEN knots_y[1]
                    WHEN bucket >= cardinality(knots_x) THEN knots_y[cardinality(knots_y)]
                    ELSE knots_y[bucket] + coalesce((top - knots_x[bucket]) * (knots_y[bucket + 1] - knots_y[bucket])
                                                    / nullif(knots_x[bucket + 1] - knots_x[bucket], 0), 0)
                END) END AS confidence
    FROM mapped m
)
SELECT action, role, object,
       score > 0 AS relation,
       confidence::real AS confidence,
       (CASE WHEN score > 0 THEN confidence ELSE 1 - confidence END)::real AS p_true,
       model_run,
       fitted_at
FROM calibrated;
COMMENT ON VIEW roar.affordance_served IS
    'What the served factorisation (roar.affordance_model) answers for every known object × (action, role), '
    'with or without a row: relation, calibrated confidence, p_true, model_run.';
GRANT SELECT ON roar.affordance_served TO roar_client, roar_learner;
"""

AFFORDANCE_VIEW = """
CREATE OR REPLACE VIEW roar.affordance AS
SELECT action, role, object, relation, confidence, p_true, provenance, source, model_run, n_observations, updated_at
FROM roar.affordance_stored
UNION ALL
SELECT s.action, s.role, s.object, s.relation, s.confidence, s.p_true, 'predicted', 'predicted', s.model_run,
       0::bigint, s.fitted_at
FROM roar.affordance_served s
WHERE NOT EXISTS (SELECT 1 FROM roar.action_object a
                  WHERE a.object = s.object AND a.action = s.action AND a.role IS NOT DISTINCT FROM s.role);
COMMENT ON VIEW roar.affordance IS
    'Consolidated answer per (action, role, object): observations first, else the prediction -- a materialised '
    'row, or the served factorisation''s answer for a cell without one.';

CREATE FUNCTION roar.predict_affordance(object text, action text, role text DEFAULT NULL)
RETURNS TABLE (relation boolean, confidence real, model_run bigint)
LANGUAGE sql STABLE SET search_path = pg_catalog, pg_temp AS $$
    SELECT s.relation, s.confidence, s.model_run FROM roar.affordance_served s
    WHERE s.object = roar.clean_name($1) AND s.action = roar.clean_name($2)
      AND s.role IS NOT DISTINCT FROM roar.clean_name($3)
$$;
COMMENT ON FUNCTION roar.predict_affordance(text, text, text) IS
    'The served factorisation''s answer for one cell (no row when it knows neither the object nor the column).';
GRANT EXECUTE ON FUNCTION roar.predict_affordance(text, text, text) TO roar_client, roar_learner;
"""

OLD_AFFORDANCE_VIEW = f"""
CREATE OR REPLACE VIEW roar.affordance AS {STORED_CELLS};
COMMENT ON VIEW roar.affordance IS
    'Consolidated answer per (action, role, object): observations first, else the prediction.';
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def _as(role: str, sql: str) -> None:
    _execute(f"SET LOCAL ROLE {role};{sql}RESET ROLE;")


def _dot_product() -> str:
    """o.factor · c.factor in plain SQL.

    This migration first used pgvector's inner product when the extension
    could be created. The embedded server's pgvector was compiled for CPUs
    with instructions that not every x86-64 machine has: on one of them the
    first served read killed its backend with SIGILL, and PostgreSQL restarts
    every session after a backend crash. Migration 0013 replaces the
    expression in databases that took the pgvector path; a fresh database
    never creates the extension.
    """
    return "(SELECT sum(x * y) FROM unnest(o.factor, c.factor) AS t (x, y))"


def upgrade() -> None:
    _as("roar_owner", TABLES + STORED_VIEW + SERVED_VIEW.format(dot=_dot_product()) + AFFORDANCE_VIEW)


def downgrade() -> None:
    _as(
        "roar_owner",
        "DROP FUNCTION roar.predict_affordance(text, text, text);"
        + OLD_AFFORDANCE_VIEW
        + "DROP VIEW roar.affordance_served, roar.affordance_stored;"
        + "DROP TABLE roar.affordance_model, roar.affordance_object_factor, roar.affordance_column_factor;",
    )
