"""SQL of `roar demo`: its example wide table and the questions it asks of what ROAR learned.

The demo's user table lives in its own schema, ``demo``, so that the tables
the docs' SQL sessions create in ``public`` (``object_object_feature``,
``action_object``) never collide with it. Its rows are a data file
(``roar/data/demo/object_object_feature.tsv``), loaded with COPY.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import psycopg

from roar.db.connect import scalar

WIDE_TABLE = "demo.object_object_feature"


def create_wide_table(owner: psycopg.Connection, client: psycopg.Connection, rows: Path) -> None:
    """The seed report's wide table, watched by ROAR, with the report's carrot row (rollable NULL). Idempotent.

    The schema is made by the owner (clients may not create schemas); the table by the client, which then owns
    it -- and only a table's owner may watch it.
    """
    with owner.transaction():
        owner.execute("CREATE SCHEMA IF NOT EXISTS demo")
        owner.execute("GRANT USAGE, CREATE ON SCHEMA demo TO roar_client")
        owner.execute("GRANT USAGE ON SCHEMA demo TO roar_filler")  # it reads and fills the watched table
    with client.transaction():
        client.execute(
            f"CREATE TABLE IF NOT EXISTS {WIDE_TABLE} "
            "(object text PRIMARY KEY, cutable boolean, rollable boolean, main_color text, edible boolean)"
        )
        client.execute("CREATE TEMP TABLE demo_rows (LIKE demo.object_object_feature) ON COMMIT DROP")
        with client.cursor().copy("COPY demo_rows FROM STDIN WITH (FORMAT csv, DELIMITER E'\\t', HEADER)") as copy:
            copy.write(rows.read_bytes())
        client.execute(f"INSERT INTO {WIDE_TABLE} SELECT * FROM demo_rows ON CONFLICT DO NOTHING")
        if client.execute("SELECT 1 FROM roar.watched_table WHERE table_name = %s", (WIDE_TABLE,)).fetchone() is None:
            client.execute("SELECT roar.watch(%s)", (WIDE_TABLE,))
        client.execute(  # the report's INSERT, as written (typos fixed)
            f"INSERT INTO {WIDE_TABLE} (object, cutable, rollable, main_color, edible) "
            "VALUES ('carrot', true, NULL, 'orange', true) ON CONFLICT DO NOTHING"
        )


def pending_tables(conn: psycopg.Connection) -> int:
    return int(scalar(conn, "SELECT count(*) FROM roar.freshness WHERE pending_changes > 0"))


def runs_since(conn: psycopg.Connection, seconds: float) -> list[tuple[str, str, int]]:
    """(table, learner, cells predicted) of the runs finished in the last ``seconds``."""
    return conn.execute(
        "SELECT table_name, learner, cells_predicted FROM roar.model_run WHERE status = 'finished' "
        "AND finished_at >= now() - make_interval(secs => %s) ORDER BY id",
        (seconds,),
    ).fetchall()


def filled_cells(conn: psycopg.Connection, cells: Sequence[tuple[str, str | None, str]]) -> list[tuple]:
    """(object, action/role, relation, confidence, provenance) of the given (action, role, object) cells."""
    return conn.execute(
        "SELECT object, action || coalesce('/' || role, ''), relation, confidence, provenance FROM roar.affordance "
        "WHERE (object, action, coalesce(role, '')) IN (SELECT * FROM unnest(%s::text[], %s::text[], %s::text[])) "
        "ORDER BY object, 2",
        ([o for _, _, o in cells], [a for a, _, _ in cells], [r or "" for _, r, _ in cells]),
    ).fetchall()


def predicted_wide_cells(conn: psycopg.Connection) -> list[tuple]:
    """(object, column, value, confidence) of the wide table's predicted cells."""
    return conn.execute(
        "SELECT row_key->>'object', column_name, value, confidence FROM roar.predicted_cell "
        "WHERE table_name = %s ORDER BY 1, 2",
        (WIDE_TABLE,),
    ).fetchall()


def stack_cells(conn: psycopg.Connection, objects: Sequence[str]) -> list[tuple[str, str, str, str, float]]:
    """(below, above, effect, source, confidence) of every stack cell among ``objects`` that has an effect."""
    return conn.execute(
        "SELECT object, other_object, effect, source, confidence FROM roar.interaction WHERE action = 'stack' "
        "AND object = ANY(%s) AND other_object = ANY(%s) AND effect IS NOT NULL",
        (list(objects), list(objects)),
    ).fetchall()


def latest_metrics(conn: psycopg.Connection, tables: Sequence[str]) -> dict[str, dict]:
    """The metrics of each table's latest finished run."""
    rows = conn.execute(
        "SELECT DISTINCT ON (table_name) table_name, metrics FROM roar.model_run "
        "WHERE status = 'finished' AND table_name = ANY(%s) ORDER BY table_name, id DESC",
        (list(tables),),
    ).fetchall()
    return dict(rows)


def most_common_stack_effect(conn: psycopg.Connection) -> str | None:
    row = conn.execute(
        "SELECT effect FROM roar.interaction WHERE action = 'stack' AND source <> 'predicted' "
        "AND effect IS NOT NULL GROUP BY effect ORDER BY count(*) DESC, effect LIMIT 1"
    ).fetchone()
    return None if row is None else row[0]
