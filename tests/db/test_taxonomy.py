"""The object taxonomy's closure (roar.object_category_closure): what it answers, and that a client's is-a graph
cannot make it unbounded (migration 0019)."""

from __future__ import annotations

import psycopg

from roar.db.connect import connect

CLOSURE = "SELECT category, depth FROM roar.object_category_closure WHERE object = 'cup' ORDER BY depth, category"


def test_a_ladder_of_is_a_edges_costs_its_categories_not_its_paths(db):
    """Two categories per level, each under both of the next: 2^30 paths, 60 categories. The statement timeout
    makes a closure that walks every path fail here instead of running (and filling the disk) without end."""
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.object (name) VALUES ('cup') ON CONFLICT DO NOTHING")
        conn.execute("INSERT INTO roar.object_category (object, category) VALUES ('cup', 'lad-a0')")
        conn.execute(
            "INSERT INTO roar.category_parent (category, parent) SELECT x || i, y || (i + 1) "
            "FROM generate_series(0, 29) i, (VALUES ('lad-a'), ('lad-b')) a (x), (VALUES ('lad-a'), ('lad-b')) b (y)"
        )
        conn.execute("SET LOCAL statement_timeout = '30s'")
        try:
            found = conn.execute(CLOSURE).fetchall()
        except psycopg.errors.QueryCanceled:
            raise AssertionError("the closure walked the paths: cancelled after 30 s") from None
    assert len(found) == 61  # lad-a0, then lad-a1 .. lad-a30 and lad-b1 .. lad-b30
    assert found[0] == ("lad-a0", 0) and ("lad-b30", 30) in found and ("lad-a30", 30) in found


def test_an_object_reached_again_through_a_cycle_is_not_its_own_category(db):
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.object (name) VALUES ('cup') ON CONFLICT DO NOTHING")
        conn.execute("INSERT INTO roar.object_category (object, category) VALUES ('cup', 'vessel.n.01')")
        conn.execute("INSERT INTO roar.category_parent (category, parent) VALUES ('vessel.n.01', 'cup'), "
                     "('cup', 'vessel.n.01'), ('vessel.n.01', 'container.n.01')")  # fmt: skip
        found = conn.execute(CLOSURE).fetchall()
    assert found == [("vessel.n.01", 0), ("container.n.01", 1)]


OUTBOX = "SELECT table_name, keys FROM roar.change WHERE keys ? 'categories' ORDER BY table_name"


def test_a_category_added_queues_both_relation_tables(db):
    """On one node a taxonomy change is news for the relation learners (they read the closure as side features):
    one outbox entry per relation table, in the writer's transaction. On a cluster it writes none
    (tests/citus/test_on_citus.py, migration 0020)."""
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.object (name) VALUES ('cup') ON CONFLICT DO NOTHING")
        conn.execute("INSERT INTO roar.object_category (object, category) VALUES ('cup', 'vessel.n.01')")
        assert conn.execute(OUTBOX).fetchall() == [("roar.action_object", {"categories": "object_category"}),
                                                   ("roar.interaction", {"categories": "object_category"})]  # fmt: skip
        conn.rollback()
        assert conn.execute(OUTBOX).fetchall() == []
