"""The category closure bounded by the categories, not by the paths between them; an object never its own category.

Revision ID: 0019
Revises: 0018
Create Date: 2026-12-20

``roar.object_category_closure`` (0015) enumerated every is-a *path* (``UNION ALL`` with a cycle check per
path). An attack showed the cost: 120 rows a client may write into ``roar.category_parent`` -- a ladder of two
categories per level, each under both of the next -- double the paths at every level; at 30 levels the
closure never finished, the learner's snapshot hung on it holding its claim, and the server's temporary
files grew by 20 GB in two minutes. The closure only needs each (object, category) once, at its smallest
depth: ``UNION`` (no ``ALL``) of (object, category, depth) keeps at most one row per category and depth,
so the work is bounded by objects × categories × 64 levels, whatever the graph; cycles end at the depth
bound. An object reached again through a cycle (cup is-a vessel is-a cup) is not its own category, as the
direct row's check already says.
"""

from __future__ import annotations

from alembic import op

revision = "0019"
down_revision = "0018"
branch_labels = None
depends_on = None

BOUNDED = """
CREATE OR REPLACE VIEW roar.object_category_closure AS
WITH RECURSIVE up (object, category, depth) AS (
    SELECT object, category, 0 FROM roar.object_category
    UNION
    SELECT u.object, p.parent, u.depth + 1
    FROM up u JOIN roar.category_parent p ON p.category = u.category
    WHERE u.depth < 64 AND p.parent <> u.object
)
SELECT object, category, min(depth) AS depth FROM up GROUP BY object, category;
"""

PATHS = """
CREATE OR REPLACE VIEW roar.object_category_closure AS
WITH RECURSIVE up (object, category, depth, path) AS (
    SELECT object, category, 0, ARRAY[category] FROM roar.object_category
    UNION ALL
    SELECT u.object, p.parent, u.depth + 1, u.path || p.parent
    FROM up u JOIN roar.category_parent p ON p.category = u.category
    WHERE NOT p.parent = ANY (u.path) AND u.depth < 64
)
SELECT object, category, min(depth) AS depth FROM up GROUP BY object, category;
"""


def upgrade() -> None:
    op.execute(BOUNDED)


def downgrade() -> None:
    op.execute(PATHS)
