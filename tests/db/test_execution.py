"""Learning from execution in the database: a step's observations and its log row, together or not at all."""

from __future__ import annotations

import uuid

import psycopg
import pytest

from roar.db import effects, execution
from roar.db.connect import connect
from roar.db.importer import ImportRejected, import_records
from roar.planning.ports import Observed


def stack_row(below: str, above: str, effect: str) -> dict[str, object]:
    return {"action": "stack", "object": below, "other_object": above, "effect": effect, "objects_below": 1.0}


def test_a_step_stores_its_observation_and_its_account(db):
    run = uuid.uuid4()
    with connect(db, "client") as conn:
        execution.record_step(conn, run, Observed("tower", 1, "place(cup,h0,h1)", "on the table",
                                                              "on the table", False))  # fmt: skip
        execution.record_step(conn, run, Observed(
            "tower", 2, "insert(cup,box)", "inserted-in", "piled-up", True, "interaction",
            [stack_row("cup", "box", "piled-up")]))  # fmt: skip
    with connect(db, "client") as conn:
        assert conn.execute(
            "SELECT object, other_object, effect, source, details->>'objects_below' FROM roar.interaction"
        ).fetchall() == [("cup", "box", "piled-up", "sim", "1")]
        assert execution.steps(conn, run) == [
            (1, "place(cup,h0,h1)", "on the table", "on the table", False),
            (2, "insert(cup,box)", "inserted-in", "piled-up", True),
        ]
        assert execution.observations_from_execution(conn) == {"roar.interaction": 1}


def test_a_refused_observation_writes_no_log_row_either(db):
    run = uuid.uuid4()
    with connect(db, "client") as conn:
        bad = [stack_row("a", "b", "fell")]
        with pytest.raises(ImportRejected, match="fell"):
            execution.record_step(
                conn,
                run,
                Observed("tower", 1, "pile(a,b,h1,h2)", "piled-up", "fell", True, "interaction", bad),
            )
        conn.rollback()
        assert execution.steps(conn, run) == []
        assert conn.execute("SELECT count(*) FROM roar.interaction").fetchone() == (0,)
        with pytest.raises(ValueError, match="exactly when it has observations"):
            execution.record_step(conn, run, Observed("tower", 1, "x", None, "y", False, "interaction"))


def test_an_executor_step_writes_affordance_observations(db):
    run = uuid.uuid4()
    row = {"action": "cut", "role": "with", "object": "knife", "relation": False}
    with connect(db, "client") as conn:
        step = Observed(
            "salad", 2, "cut(cucumber,knife,board)", "cutWith(knife)", "!cutWith(knife)", True, "action_object", [row]
        )
        execution.record_step(conn, run, step)
        assert conn.execute("SELECT relation, source FROM roar.action_object").fetchall() == [(False, "observed")]
        assert execution.observations_from_execution(conn) == {"roar.action_object": 1}


def test_the_learner_has_no_right_on_the_log(db):
    with connect(db, "learner", autocommit=True) as conn, pytest.raises(psycopg.errors.InsufficientPrivilege):
        conn.execute("SELECT * FROM roar.execution_step")


def test_stack_effects_give_the_observed_effect_first_then_the_prediction(db):
    with connect(db, "client") as conn:
        import_records(conn, [stack_row("cup", "box", "piled-up"), stack_row("box", "cup", "piled-up")],
                       "interaction", "sim")  # fmt: skip
        import_records(conn, [stack_row("cup", "box", "inserted-in")], "interaction", "observed")
    with connect(db, "learner") as conn:
        run = conn.execute("INSERT INTO roar.model_run (table_name, learner, status) VALUES ('roar.interaction', "
                           "'test', 'finished') RETURNING id").fetchone()[0]  # fmt: skip
        insert = (
            "INSERT INTO roar.interaction (action, object, other_object, effect, confidence, source, model_run) "
            "VALUES ('stack', %s, %s, %s, %s, 'predicted', %s)"
        )
        for below, above, effect, p in [("ball", "cup", "tumbled-over", 0.7), ("cup", "ball", "inserted-in", 0.9)]:
            conn.execute(insert, (below, above, effect, p, run))
        conn.commit()
    with connect(db, "client") as conn:
        found = effects.stack_effects(conn, ["cup", "box", "ball"])
    assert found[("box", "cup")] == ("piled-up", 1.0, "observed")
    effect, share, provenance = found[("cup", "box")]  # two sources disagree: a tie, broken by name
    assert (effect, share, provenance) == ("inserted-in", 0.5, "observed")
    assert found[("cup", "ball")] == ("inserted-in", pytest.approx(0.9), "predicted")
    assert found[("ball", "cup")][0] == "tumbled-over"
    assert ("box", "ball") not in found


def test_a_step_key_another_client_took_first_does_not_stop_the_execution(db):
    """Any client may log a step (through roar.record_execution_step): one logged first at this execution's
    next step must not roll the step back."""
    run = uuid.uuid4()
    with connect(db, "client", autocommit=True) as other:
        other.execute("SELECT roar.record_execution_step(%s, 'forged', 2, 'forged', NULL, 'forged', false)", (run,))
    with connect(db, "client") as conn:
        execution.record_step(conn, run, Observed(
            "tower", 2, "insert(cup,box)", "inserted-in", "piled-up", True, "interaction",
            [stack_row("cup", "box", "piled-up")]))  # fmt: skip
        assert conn.execute("SELECT count(*) FROM roar.interaction").fetchone() == (1,)  # the observation stays


def test_the_log_is_written_only_with_the_observations_it_counts(db):
    """Issue 23: the client role could INSERT into roar.execution_step, and one forged row made `roar status`
    report every observation as "from execution". Now the log is written only by
    roar.record_execution_step, which writes the step's observations itself and counts those."""
    run = uuid.uuid4()
    with connect(db, "client", autocommit=True) as conn:
        import_records(conn, [stack_row(f"cup-{i}", "box", "piled-up") for i in range(5)], "interaction", "sim")
        with pytest.raises(psycopg.errors.InsufficientPrivilege):
            conn.execute("INSERT INTO roar.execution_step (execution, task, step, action, observed, deviated, "
                         "table_name, observations) VALUES (%s, 'forged', 1, 'forged', 'forged', false, "
                         "'roar.interaction', 1000000)", (run,))  # fmt: skip
        with pytest.raises(psycopg.errors.InsufficientPrivilege):
            conn.execute("UPDATE roar.execution_step SET observations = 1000000")
        # the function has no count to forge: a step naming a table without observations is refused
        with pytest.raises(psycopg.errors.CheckViolation, match="exactly when it has observations"):
            conn.execute("SELECT roar.record_execution_step(%s, 'forged', 1, 'forged', NULL, 'forged', false, "
                         "'roar.interaction', '[]')", (run,))  # fmt: skip
        assert execution.observations_from_execution(conn) == {}
    with connect(db, "client") as conn:
        execution.record_step(conn, run, Observed("tower", 1, "insert(cup,box)", "inserted-in", "piled-up", True,
                                                  "interaction", [stack_row("cup-0", "box", "piled-up")]))  # fmt: skip
        assert execution.observations_from_execution(conn) == {"roar.interaction": 1}
        [(source, below)] = conn.execute("SELECT source, details->>'objects_below' FROM roar.interaction "
                                         "WHERE object = 'cup-0'").fetchall()  # fmt: skip
        assert (source, below) == ("sim", "1")
