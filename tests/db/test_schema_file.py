"""roar/db/schema.sql is the schema the migrations build (regenerate with `python -m roar.db.schema`)."""

from __future__ import annotations

from roar.db import schema


def test_schema_sql_is_what_the_migrations_build(db):
    committed = schema.TARGET.read_text().split("\n\n", 1)[1]  # after the two-line header
    assert committed == schema.dump(db.database_url), "roar/db/schema.sql is out of date: python -m roar.db.schema"
