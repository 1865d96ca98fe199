"""Set-based ingest: the per-row rule functions become inlinable, so a 100,000-row batch stops paying a call each.

Revision ID: 0017
Revises: 0016
Create Date: 2026-12-19

Profiling ``roar import`` (issue 26) found that the rules themselves cost little; calling them did. Every
``roar`` function runs with ``SET search_path = pg_catalog, pg_temp`` (0009), and PostgreSQL never inlines a
function with a ``SET`` clause: each call saves and restores the setting and starts the SQL executor, about
5 µs on this machine. The write path calls them per row and per name -- ``roar.clean_name`` three times a
row in the staging, three more in the merge, the ``CHECK`` constraints ``roar.valid_confidence`` and
``roar.sources()`` once more each -- so 200,000 rows spent tens of seconds entering and leaving functions.

The small rule functions are now written so that they need no ``SET`` (every function, operator and type in
their bodies is qualified with ``pg_catalog``; ``pg_temp`` is never searched for functions or operators), and
PostgreSQL inlines them into the statement that calls them, the ``CHECK`` constraints included. A hostile
``search_path`` still changes nothing: there is no unqualified name left to resolve.

``roar.clean_name`` keeps its rule and gains a fast path: a name of printable ASCII without upper case and
with single spaces between words (``big knife``, ``cup-large``, ``s_1``) is returned as it is, because the
whole cleaning is the identity on it (NFKC leaves ASCII alone, ``lower`` leaves it alone, and there is no
white space to fold or invisible character to drop). Anything else goes through the full rule, unchanged,
now named ``roar.clean_name_unicode`` (``tests/db/test_ingest_sql.py`` checks the two agree).
"""

from __future__ import annotations

from alembic import op

revision = "0017"
down_revision = "0016"
branch_labels = None
depends_on = None

# printable ASCII without A-Z, words separated by single spaces: what the full cleaning leaves as it is
PLAIN_NAME = r"^[!-@[-~]+( [!-@[-~]+)*$"

UPGRADE = rf"""
DO $$
BEGIN
    EXECUTE replace(pg_get_functiondef('roar.clean_name(text)'::regprocedure),
                    'FUNCTION roar.clean_name(', 'FUNCTION roar.clean_name_unicode(');
END
$$;
COMMENT ON FUNCTION roar.clean_name_unicode(text) IS
    'The whole name rule (white space, invisible characters, NFKC, case, spaces); roar.clean_name calls it '
    'for every name that is not plain lower-case ASCII.';

CREATE OR REPLACE FUNCTION roar.clean_name(raw text) RETURNS text
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT CASE WHEN raw OPERATOR(pg_catalog.~) '{PLAIN_NAME}'::pg_catalog.text THEN raw
                ELSE roar.clean_name_unicode(raw) END
$$;

CREATE OR REPLACE FUNCTION roar.confidence_range() RETURNS numrange
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT '[0, 1]'::pg_catalog.numrange
$$;

CREATE OR REPLACE FUNCTION roar.valid_confidence(confidence double precision) RETURNS boolean
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT confidence IS NULL
        OR (confidence::pg_catalog.numeric OPERATOR(pg_catalog.<@) roar.confidence_range())  -- 'NaN' is in no range
$$;

CREATE OR REPLACE FUNCTION roar.finite(value double precision) RETURNS boolean
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT value IS NULL
        OR NOT value OPERATOR(pg_catalog.=) ANY ('{{NaN,Infinity,-Infinity}}'::pg_catalog.float8[])
$$;

CREATE OR REPLACE FUNCTION roar.sources() RETURNS text[]
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT '{{observed,mined,planner,sim,wordnet,predicted}}'::pg_catalog.text[]
$$;

CREATE OR REPLACE FUNCTION roar.observation_sources() RETURNS text[]
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
    SELECT pg_catalog.array_remove(roar.sources(), 'predicted'::pg_catalog.text)
$$;
"""

DOWNGRADE = """
DO $$
BEGIN
    EXECUTE replace(pg_get_functiondef('roar.clean_name_unicode(text)'::regprocedure),
                    'FUNCTION roar.clean_name_unicode(', 'FUNCTION roar.clean_name(');
END
$$;
DROP FUNCTION roar.clean_name_unicode(text);

CREATE OR REPLACE FUNCTION roar.confidence_range() RETURNS numrange
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT '[0, 1]'::numrange
$$;

CREATE OR REPLACE FUNCTION roar.valid_confidence(confidence double precision) RETURNS boolean
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT confidence IS NULL OR (confidence::numeric <@ roar.confidence_range())  -- 'NaN' is in no range
$$;

CREATE OR REPLACE FUNCTION roar.finite(value double precision) RETURNS boolean
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT value IS NULL OR value NOT IN ('NaN', 'Infinity', '-Infinity')
$$;

CREATE OR REPLACE FUNCTION roar.sources() RETURNS text[]
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT '{observed,mined,planner,sim,wordnet,predicted}'::text[]
$$;

CREATE OR REPLACE FUNCTION roar.observation_sources() RETURNS text[]
    LANGUAGE sql IMMUTABLE PARALLEL SAFE SET search_path = pg_catalog, pg_temp AS $$
    SELECT array_remove(roar.sources(), 'predicted')
$$;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(f"SET LOCAL ROLE roar_owner;{sql}RESET ROLE;")


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
