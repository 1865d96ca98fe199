"""Issue 27 in the database: an executed step's context kept beside the pair trial, and the monitor's removals."""

from __future__ import annotations

import uuid

import psycopg
import pytest
from alembic import command

from roar.db import context, execution, migrate
from roar.db.connect import connect
from roar.db.importer import ImportRejected, import_records
from roar.planning.ports import Observed


def release(below: str, above: str, effect: str, top: str, support: str | None, levels: int) -> dict[str, object]:
    return {"action": "stack", "object": below, "other_object": above, "effect": effect, "top": top,
            "support": support, "levels": levels, "objects_below": 2.0}  # fmt: skip


def test_a_context_observation_is_stored_beside_the_pair_trial(db):
    """The tower shows piled-up where the bare pair trial showed inserted-in: both are kept, each with its source."""
    run = uuid.uuid4()
    with connect(db, "client") as conn:
        import_records(conn, [{"action": "stack", "object": "cup", "other_object": "box", "effect": "inserted-in"}],
                       "interaction", "sim")  # fmt: skip
        execution.record_step(conn, run, Observed("tower", 3, "insert(cup,box)", "inserted-in", "piled-up", True,
                                                  "interaction", [release("cup", "box", "piled-up", "cup", "bowl", 1)]))
        execution.record_step(conn, run, Observed("tower", 4, "insert(box,ball)", "inserted-in", "tumbled-over", True,
                                                  "interaction", [release("box", "ball", "tumbled-over", "box", "cup",
                                                                          2)]))  # fmt: skip
        pairs = conn.execute("SELECT object, other_object, effect, source FROM roar.interaction ORDER BY id").fetchall()
        assert pairs == [("cup", "box", "inserted-in", "sim"), ("box", "ball", "tumbled-over", "sim")]
        rows = conn.execute("SELECT execution, step, action, object, other_object, top, support, levels, effect, "
                            "source, details FROM roar.tower_context ORDER BY step").fetchall()  # fmt: skip
        assert rows == [
            (run, 3, "stack", "cup", "box", "cup", "bowl", 1, "piled-up", "sim", {"objects_below": 2.0}),
            (run, 4, "stack", "box", "ball", "box", "cup", 2, "tumbled-over", "sim", {"objects_below": 2.0}),
        ]
        assert context.stack_contexts(conn, ["cup", "box", "bowl"]) == [("cup", "bowl", 1, "box", "piled-up")]
        assert execution.observations_from_execution(conn) == {"roar.interaction": 2}


def test_a_removal_is_a_context_observation_only(db):
    run = uuid.uuid4()
    removal = {"action": "unstack", "object": "cup", "other_object": "box", "effect": "lifted-off", "top": "box",
               "support": "cup", "levels": 2, "rest_travel": 0.001}  # fmt: skip
    with connect(db, "client") as conn:
        execution.record_step(conn, run, Observed("tower", 5, "unstack(cup,box,h2,h1)", "lifted-off", "lifted-off",
                                                  False, "tower_context", [removal]))  # fmt: skip
        assert conn.execute("SELECT count(*) FROM roar.interaction").fetchone() == (0,)
        assert conn.execute("SELECT action, object, other_object, effect, details->>'rest_travel' "
                            "FROM roar.tower_context").fetchall() == [("unstack", "cup", "box", "lifted-off", "0.001")]
        assert execution.steps(conn, run) == [(5, "unstack(cup,box,h2,h1)", "lifted-off", "lifted-off", False)]
        assert execution.observations_from_execution(conn) == {"roar.tower_context": 1}


def test_a_bad_context_observation_writes_nothing(db):
    run = uuid.uuid4()
    with connect(db, "client") as conn:
        with pytest.raises(ImportRejected, match="fell"):
            execution.record_step(conn, run, Observed("tower", 2, "pile(a,b,h1,h2)", "piled-up", "fell", True,
                                                      "interaction", [release("a", "b", "fell", "a", None, 1)]))
        conn.rollback()
        with pytest.raises(ImportRejected, match="action unstack"):
            execution.record_step(conn, run, Observed("tower", 2, "x", None, "y", True, "tower_context",
                                                      [release("a", "b", "piled-up", "a", None, 1)]))  # fmt: skip
        conn.rollback()
        for table in ("interaction", "tower_context", "execution_step"):
            assert conn.execute(f"SELECT count(*) FROM roar.{table}").fetchone() == (0,)


def test_the_migration_goes_down_and_up_again(db):
    url = db.database_url
    config = migrate._config()
    with migrate._engine(url).begin() as conn:
        config.attributes["connection"] = conn
        command.downgrade(config, "0015")
    with psycopg.connect(url) as conn:
        assert conn.execute("SELECT to_regclass('roar.tower_context')").fetchone() == (None,)
    migrate.upgrade(url)
    with connect(db, "client") as conn:
        execution.record_step(conn, uuid.uuid4(), Observed("tower", 2, "insert(cup,box)", "inserted-in", "piled-up",
                                                           True, "interaction",
                                                           [release("cup", "box", "piled-up", "cup", None, 1)]))
        assert conn.execute("SELECT count(*) FROM roar.tower_context").fetchone() == (1,)


def test_a_re_plan_reads_the_context_just_written_back(db):
    """DatabaseContext reads roar.tower_context at each call: the step written a moment ago is the effect."""
    from roar.planning.adapters.database import DatabaseContext
    from roar.planning.context import Context

    with connect(db, "client") as conn:
        contexts = DatabaseContext(conn, learn=False)
        before = contexts(["cup", "box", "bowl"]).effect(Context("cup", "bowl", 1), "box", {})
        execution.record_step(conn, uuid.uuid4(), Observed("tower", 3, "insert(cup,box)", "inserted-in", "piled-up",
                                                           True, "interaction",
                                                           [release("cup", "box", "piled-up", "cup", "bowl", 1)]))
        after = contexts(["cup", "box", "bowl"]).effect(Context("cup", "bowl", 1), "box", {})
    assert before is None
    assert after is not None and (after.effect, after.confidence, after.provenance) == ("piled-up", 1.0, "observed")
