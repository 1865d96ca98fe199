"""roar/vocabulary.py is what the migrated database says (regenerate with `python -m roar.db.vocabulary`)."""

from __future__ import annotations

import psycopg

from roar.db import vocabulary


def test_the_generated_vocabulary_is_the_databases(db):
    with psycopg.connect(db.database_url) as conn:
        assert vocabulary.TARGET.read_text() == vocabulary.render(conn)
