"""Confidence by evidence in the served view, an object taxonomy, and the categories of objects a role takes.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-19

Calibration (roar.learners.calibration.Calibrator, issue 22/24). A served
affordance cell's confidence was σ(|score| / T) through one isotonic map. The
calibrator now tells apart the evidence behind a cell: an ordinary cell, a
cell of a column whose observations all agree, a cell of an object nobody
observed (predicted from its categories and features). Per stratum s the
top probability p becomes σ(a_s · logit(p) + b_s + c_s · u), u how many
observations stand behind the cell's object and column, then the pooled
isotonic map; ``roar.calibrate_top`` is that function, evaluated by the view
from the stored θ -- tests check it agrees with the Python.

* ``roar.affordance_model.calibration``: θ per stratum (ordinary, unanimous column, unobserved object), each
  ``calibration_width`` long: [a, b, then one coefficient per covariate];
* ``roar.affordance_object_factor.observations``, ``roar.affordance_column_factor.observations`` and
  ``.stratum``: each cell's stratum and covariates (log(1 + observed cells) of its object and its column);
* ``roar.affordance_served``: the learner's answer with its calibrated confidence (at least one half: a
  calibrator that finds the learner wrong more often than not in some stratum says so with ½).

Taxonomy. Objects have categories, with provenance like every other fact:

* ``roar.object_category (object, category, source, confidence, sense, note)``: object is-a category; ``sense``
  is how the object's name was read when a lexicon resolved it (a WordNet synset, e.g. ``zucchini.n.02``), and
  ``note`` how that sense was chosen;
* ``roar.category_parent (category, parent, source)``: category is-a parent;
* ``roar.object_category_closure``: every category of an object, with its depth (0: its own);
* ``roar.role_category (action, role, category)``: the objects that can fill a role (``cut``/``with``: tools);
  role NULL is the acted-on object. Cells outside are neither predicted nor suggested.

A change to any of them enters the outbox of ``roar.action_object`` and ``roar.interaction``: their learners
take the category closure as side features, so they learn again. The source ``wordnet`` joins the vocabulary.
"""

from __future__ import annotations

from alembic import op

revision = "0015"
down_revision = "0014"
branch_labels = None
depends_on = None

SOURCES = """
CREATE OR REPLACE FUNCTION roar.sources() RETURNS text[]
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT '{observed,mined,planner,sim,wordnet,predicted}'::text[]
$$;
"""

CALIBRATION = """
CREATE FUNCTION roar.calibrate_top(x double precision, u double precision[], theta double precision[],
                                   knots_x double precision[], knots_y double precision[])
RETURNS double precision LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    -- q = σ(θ1 · x + θ2 + Σ θ(k+2) · u(k)), x = logit(top probability) capped as Python caps it (p in
    -- [1e-6, 1 - 1e-6]), u the cell's covariates; then numpy.interp over the isotonic knots (flat beyond the ends)
    WITH platt AS (
        SELECT 1 / (1 + exp(-greatest(least(
            theta[1] * least(greatest(x, -13.815509557963774), 13.815509557963774) + theta[2]
            + coalesce((SELECT sum(theta[k + 2] * u[k]) FROM generate_subscripts(u, 1) AS k), 0),
            700), -700))) AS q
    ), bucket AS (
        SELECT q, CASE WHEN knots_x IS NULL THEN NULL ELSE width_bucket(q, knots_x) END AS i FROM platt
    )
    SELECT CASE
        WHEN knots_x IS NULL OR cardinality(knots_x) = 0 THEN q
        WHEN i = 0 THEN knots_y[1]
        WHEN i >= cardinality(knots_x) THEN knots_y[cardinality(knots_y)]
        ELSE knots_y[i] + coalesce((q - knots_x[i]) * (knots_y[i + 1] - knots_y[i])
                                   / nullif(knots_x[i + 1] - knots_x[i], 0), 0)
    END FROM bucket
$$;
COMMENT ON FUNCTION roar.calibrate_top(double precision, double precision[], double precision[], double precision[],
                                       double precision[]) IS
    'The calibrated probability that a prediction is right, from logit(its top probability) and its covariates: '
    'roar.learners.calibration.Calibrator.top, evaluated in SQL for the served cells.';

ALTER TABLE roar.affordance_model
    ADD COLUMN calibration double precision[] NOT NULL DEFAULT '{1,0,0,0,1,0,0,0,1,0,0,0,1,0,0,0}',
    ADD COLUMN calibration_width smallint NOT NULL DEFAULT 4 CHECK (calibration_width >= 2);
COMMENT ON COLUMN roar.affordance_model.calibration IS
    'The calibrator''s θ per evidence stratum (ordinary, unanimous column, one-sided sources only, unobserved '
    'object), each '
    'calibration_width long: [a, b, coefficient of log(1 + the object''s observations), of the column''s].';
ALTER TABLE roar.affordance_object_factor ADD COLUMN observations integer NOT NULL DEFAULT 0;
ALTER TABLE roar.affordance_column_factor ADD COLUMN observations integer NOT NULL DEFAULT 0,
    ADD COLUMN stratum smallint NOT NULL DEFAULT 0 CHECK (stratum BETWEEN 0 AND 2),
    ADD COLUMN one_sided_p_true real CHECK (one_sided_p_true BETWEEN 0 AND 1);
COMMENT ON COLUMN roar.affordance_column_factor.one_sided_p_true IS
    'For a column only one-sided sources observed (stratum 2): the probability of true in any of its cells, '
    'from how common its value is in the columns where sources disagreed (roar.worker.evidence.value_shares).';
COMMENT ON COLUMN roar.affordance_column_factor.stratum IS
    'The evidence behind the column''s cells: 0 ordinary, 1 its observations all agree, 2 only one-sided '
    'sources (web mining: what affords, never what does not) observed it.';

CREATE OR REPLACE VIEW roar.affordance_served AS
WITH scored AS (
    SELECT c.action, c.role, o.object, m.model_run, m.fitted_at,
           m.score_offset + o.bias + c.bias + (SELECT sum(x * y) FROM unnest(o.factor, c.factor) AS t (x, y)) AS score,
           m.temperature, m.knots_x, m.knots_y, m.calibration, m.calibration_width AS w,
           CASE WHEN c.stratum = 2 THEN 3 WHEN o.observations = 0 THEN 4 ELSE c.stratum + 1 END AS stratum,
           c.one_sided_p_true,
           ARRAY[ln(1 + o.observations), ln(1 + c.observations)] AS u
    FROM roar.affordance_model m
    CROSS JOIN roar.affordance_object_factor o
    CROSS JOIN roar.affordance_column_factor c
), calibrated AS (
    SELECT s.*, roar.calibrate_top(abs(score) / temperature, u, calibration[(stratum - 1) * w + 1 : stratum * w],
                                   knots_x, knots_y) AS raw_q
    FROM scored s
), floored AS (
    -- the learner's answer stays the likelier one (Calibrator.transform), but where only one-sided sources
    -- spoke: that confidence is about the value, and below one half the other value is the answer
    SELECT c.*, CASE WHEN stratum = 3 THEN raw_q ELSE greatest(0.5 + 1e-6, raw_q) END AS q
    FROM calibrated c
), answered AS (
    SELECT f.*, coalesce(one_sided_p_true, CASE WHEN score > 0 THEN q ELSE 1 - q END) AS p
    FROM floored f
)
SELECT action, role, object,
       p > 0.5 AS relation,
       greatest(p, 1 - p)::real AS confidence,
       p::real AS p_true,
       model_run,
       fitted_at
FROM answered;
"""

TAXONOMY = """
CREATE TABLE roar.object_category (
    id bigint GENERATED ALWAYS AS IDENTITY,
    object text NOT NULL REFERENCES roar.object (name),
    category text NOT NULL,
    source text NOT NULL DEFAULT 'observed',
    confidence real,
    sense text,
    note text,
    created_at timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT object_category_source_known CHECK (source = ANY (roar.observation_sources())),
    CONSTRAINT object_category_confidence_in_range CHECK (roar.valid_confidence(confidence)),
    CONSTRAINT object_category_not_itself CHECK (object <> category),
    CONSTRAINT object_category_once UNIQUE (object, category, source),
    PRIMARY KEY (object, id)  -- the object first: distributed by object on Citus, the key stays shard-local
);
COMMENT ON TABLE roar.object_category IS
    'Object is-a category, with provenance (source, confidence, created_at); sense: how a lexicon read the '
    'object''s name (a WordNet synset), note: how that sense was chosen. The learners take every category of an '
    'object (roar.object_category_closure) as side features.';
CREATE INDEX object_category_category ON roar.object_category (category);

CREATE TABLE roar.category_parent (
    category text NOT NULL,
    parent text NOT NULL,
    source text NOT NULL DEFAULT 'observed',
    created_at timestamptz NOT NULL DEFAULT now(),
    PRIMARY KEY (category, parent, source),
    CONSTRAINT category_parent_source_known CHECK (source = ANY (roar.observation_sources())),
    CONSTRAINT category_parent_not_itself CHECK (category <> parent)
);
COMMENT ON TABLE roar.category_parent IS 'Category is-a parent (a WordNet hypernym, or a person''s statement).';

CREATE TABLE roar.role_category (
    action text NOT NULL REFERENCES roar.action (name) ON UPDATE CASCADE ON DELETE CASCADE,
    role text,
    category text NOT NULL,
    created_at timestamptz NOT NULL DEFAULT now(),
    CONSTRAINT role_category_once UNIQUE NULLS NOT DISTINCT (action, role)
);
COMMENT ON TABLE roar.role_category IS
    'The objects that can fill an action''s role: those of this category (or below it). Role NULL: the acted-on '
    'object; for a pair action of roar.interaction the other object fills the action''s first role. Cells '
    'outside are neither predicted nor suggested.';

CREATE FUNCTION roar.normalize_category() RETURNS trigger LANGUAGE plpgsql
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
CREATE TRIGGER object_category_normalize BEFORE INSERT OR UPDATE ON roar.object_category
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_category();
CREATE TRIGGER category_parent_normalize BEFORE INSERT OR UPDATE ON roar.category_parent
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_category();
CREATE TRIGGER role_category_normalize BEFORE INSERT OR UPDATE ON roar.role_category
    FOR EACH ROW EXECUTE FUNCTION roar.normalize_category();

CREATE FUNCTION roar.categories_changed() RETURNS trigger LANGUAGE plpgsql SECURITY DEFINER
SET search_path = pg_catalog, pg_temp AS $$
BEGIN
    -- the relation learners take the category closure as side features: both tables learn again
    INSERT INTO roar.change (table_name, op, keys)
    SELECT t, 'UPDATE', jsonb_build_object('categories', TG_TABLE_NAME)
    FROM unnest(ARRAY['roar.action_object', 'roar.interaction']) AS t;
    PERFORM pg_notify('roar_change', 'roar.action_object');
    PERFORM pg_notify('roar_change', 'roar.interaction');
    RETURN NULL;
END
$$;
CREATE TRIGGER object_category_changed AFTER INSERT OR UPDATE OR DELETE ON roar.object_category
    FOR EACH STATEMENT EXECUTE FUNCTION roar.categories_changed();
CREATE TRIGGER category_parent_changed AFTER INSERT OR UPDATE OR DELETE ON roar.category_parent
    FOR EACH STATEMENT EXECUTE FUNCTION roar.categories_changed();
CREATE TRIGGER role_category_changed AFTER INSERT OR UPDATE OR DELETE ON roar.role_category
    FOR EACH STATEMENT EXECUTE FUNCTION roar.categories_changed();

CREATE VIEW roar.object_category_closure AS
WITH RECURSIVE up (object, category, depth, path) AS (
    SELECT object, category, 0, ARRAY[category] FROM roar.object_category
    UNION ALL
    SELECT u.object, p.parent, u.depth + 1, u.path || p.parent
    FROM up u JOIN roar.category_parent p ON p.category = u.category
    WHERE NOT p.parent = ANY (u.path) AND u.depth < 64
)
SELECT object, category, min(depth) AS depth FROM up GROUP BY object, category;
COMMENT ON VIEW roar.object_category_closure IS
    'Every category of an object and above it (cycles cut), with the shortest depth (0: a direct category).';

GRANT SELECT, INSERT, UPDATE, DELETE ON roar.object_category, roar.category_parent, roar.role_category
    TO roar_client;
GRANT SELECT ON roar.object_category, roar.category_parent, roar.role_category, roar.object_category_closure
    TO roar_learner;
GRANT SELECT ON roar.object_category_closure TO roar_client;
"""


OLD_SERVED_VIEW = """
CREATE OR REPLACE VIEW roar.affordance_served AS
WITH scored AS (
    SELECT c.action, c.role, o.object, m.model_run, m.fitted_at, m.knots_x, m.knots_y,
           (m.score_offset + o.bias + c.bias + (SELECT sum(x * y) FROM unnest(o.factor, c.factor) AS t (x, y))) / m.temperature AS score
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
"""
OLD_SOURCES = """
CREATE OR REPLACE FUNCTION roar.sources() RETURNS text[]
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT '{observed,mined,planner,sim,predicted}'::text[]
$$;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(f"SET LOCAL ROLE roar_owner;{sql}RESET ROLE;")


def upgrade() -> None:
    _execute(SOURCES + CALIBRATION + TAXONOMY)


def downgrade() -> None:
    _execute(
        "DROP VIEW roar.object_category_closure; DROP TABLE roar.role_category, roar.category_parent, "
        "roar.object_category; DROP FUNCTION roar.categories_changed(), roar.normalize_category();"
        + OLD_SERVED_VIEW
        + "ALTER TABLE roar.affordance_model DROP COLUMN calibration, DROP COLUMN calibration_width;"
        "ALTER TABLE roar.affordance_object_factor DROP COLUMN observations;"
        "ALTER TABLE roar.affordance_column_factor DROP COLUMN observations, DROP COLUMN stratum, "
        "DROP COLUMN one_sided_p_true;"
        "DROP FUNCTION roar.calibrate_top(double precision, double precision[], double precision[], "
        "double precision[], double precision[]);" + OLD_SOURCES
    )
