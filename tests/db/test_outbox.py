"""The durable outbox and its NOTIFY: written in the same transaction, delivered on commit only."""

from __future__ import annotations

import pytest

from roar.db.connect import connect


@pytest.fixture
def listener(db):
    with connect(db, "learner", autocommit=True) as conn:
        conn.execute("LISTEN roar_change")
        yield conn


def pending(listener, timeout=0.5):
    return [n.payload for n in listener.notifies(timeout=timeout)]


def changes(conn):
    return conn.execute("SELECT table_name, op, keys FROM roar.change ORDER BY id").fetchall()


def test_commit_records_changes_and_notifies_once_per_table(db, listener):
    with connect(db, "client") as client:
        with client.transaction():
            client.execute(
                "INSERT INTO roar.action_object (action, role, object, relation) "
                "VALUES ('cut', 'with', 'knife', true), ('cut', NULL, 'banana', NULL)"
            )
            client.execute(
                "INSERT INTO roar.object_feature (object, feature, relation) VALUES ('banana', 'soft', true)"
            )
            assert pending(listener, timeout=0.2) == []  # nothing before COMMIT
        assert pending(listener) == ["roar.action_object", "roar.object_feature"]
        assert changes(client) == [
            ("roar.action_object", "INSERT", {"action": "cut", "role": "with", "object": "knife"}),
            ("roar.action_object", "INSERT", {"action": "cut", "role": None, "object": "banana"}),
            ("roar.object_feature", "INSERT", {"object": "banana", "feature": "soft"}),
        ]


def test_rollback_leaves_no_change_and_no_notification(db, listener):
    with connect(db, "client") as client:
        client.execute("INSERT INTO roar.interaction (action, object, effect) VALUES ('push', 'box', 'pushed')")
        client.rollback()
        assert changes(client) == []
    assert pending(listener) == []


def test_updates_and_deletes_are_recorded(db, listener):
    with connect(db, "client", autocommit=True) as client:
        client.execute("INSERT INTO roar.interaction (action, object, effect) VALUES ('push', 'box', 'pushed')")
        client.execute("UPDATE roar.interaction SET effect = 'toppled'")
        client.execute("DELETE FROM roar.interaction")
        ops = [op for _, op, _ in changes(client)]
    assert ops == ["INSERT", "UPDATE", "DELETE"]
    assert pending(listener) == ["roar.interaction"] * 3


def test_the_learners_predictions_are_not_news(db, listener):
    with connect(db, "learner", autocommit=True) as learner:
        run = learner.execute(
            "INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.action_object', 't') RETURNING id"
        ).fetchone()[0]
        learner.execute(
            "INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run) "
            "VALUES ('cut', 'pear', true, 0.7, 'predicted', %s)",
            (run,),
        )
        assert changes(learner) == []
    assert pending(listener) == []


def test_a_statement_touching_many_rows_costs_one_outbox_insert_statement(db):
    with connect(db, "client", autocommit=True) as client:
        client.execute(
            "INSERT INTO roar.object_feature (object, feature, value) "
            "SELECT 'obj' || i, 'height', i FROM generate_series(1, 500) AS i"
        )
        assert client.execute("SELECT count(*), count(DISTINCT txid) FROM roar.change").fetchone() == (500, 1)


def test_a_statement_beyond_the_cell_limit_records_one_row_for_all_its_cells(db, listener):
    with connect(db, "client", autocommit=True) as client:
        limit = client.execute("SELECT roar.outbox_cell_limit()").fetchone()[0]
        client.execute(
            "INSERT INTO roar.object_feature (object, feature, value) "
            "SELECT 'obj' || i, 'height', i FROM generate_series(1, %s) AS i",
            (limit,),
        )
        client.execute(
            "INSERT INTO roar.object_feature (object, feature, value) "
            "SELECT 'big' || i, 'height', i FROM generate_series(1, %s) AS i",
            (limit + 1,),
        )
        entries = client.execute(
            "SELECT txid, count(*), sum(rows), min(keys::text) FROM roar.change GROUP BY txid ORDER BY txid"
        ).fetchall()
        assert [row[1:3] for row in entries] == [(limit, limit), (1, limit + 1)]  # per cell, then one for all
        assert entries[1][3] == f'{{"rows": {limit + 1}}}'
        assert client.execute(
            "SELECT pending_changes FROM roar.freshness WHERE table_name = 'roar.object_feature'"
        ).fetchone() == (2 * limit + 1,)
    assert pending(listener) == ["roar.object_feature"] * 2
