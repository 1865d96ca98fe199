"""Role rules enforced by PostgreSQL: clients cannot forge predictions or the outbox."""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect


@pytest.fixture
def client(db):
    with connect(db, "client", autocommit=True) as conn:
        yield conn


@pytest.fixture
def learner(db):
    with connect(db, "learner", autocommit=True) as conn:
        yield conn


def new_run(learner) -> int:
    return learner.execute(
        "INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.action_object', 'test') RETURNING id"
    ).fetchone()[0]


def test_connections_really_use_the_roles(client, learner):
    assert client.execute("SELECT current_user").fetchone() == ("roar_client",)
    assert learner.execute("SELECT current_user").fetchone() == ("roar_learner",)


def test_client_cannot_write_a_predicted_row(client):
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="only roar_learner may write predictions"):
        client.execute(
            "INSERT INTO roar.action_object (action, object, relation, confidence, source) "
            "VALUES ('cut', 'apple', true, 0.9, 'predicted')"
        )
    assert client.execute("SELECT count(*) FROM roar.action_object").fetchone() == (0,)


def test_client_cannot_create_model_runs_or_touch_the_outbox(client):
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("INSERT INTO roar.model_run (table_name, learner) VALUES ('x', 'forged')")
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("INSERT INTO roar.change (table_name, op, keys) VALUES ('x', 'INSERT', '{}')")
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("DELETE FROM roar.change")


def test_client_cannot_attach_a_model_run(client, learner):
    run = new_run(learner)
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute(
            "INSERT INTO roar.action_object (action, object, relation, model_run) VALUES ('cut', 'apple', true, %s)",
            (run,),
        )


def test_learner_writes_predictions_and_a_client_write_turns_them_into_observations(client, learner):
    run = new_run(learner)
    learner.execute(
        "INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run) "
        "VALUES ('cut', 'banana', true, 0.8, 'predicted', %s)",
        (run,),
    )
    assert client.execute("SELECT provenance FROM roar.affordance").fetchone() == ("predicted",)
    client.execute("UPDATE roar.action_object SET relation = false, confidence = 1 WHERE object = 'banana'")
    row = client.execute("SELECT relation, source, model_run FROM roar.action_object").fetchone()
    assert row == (False, "observed", None)
    # and the client cannot flip it back into a prediction
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("UPDATE roar.action_object SET source = 'predicted' WHERE object = 'banana'")


def test_prediction_without_run_is_rejected_even_for_the_learner(learner):
    with pytest.raises(psycopg.errors.CheckViolation, match="prediction_has_run"):
        learner.execute(
            "INSERT INTO roar.action_object (action, object, relation, confidence, source) "
            "VALUES ('cut', 'apple', true, 0.9, 'predicted')"
        )


def test_no_application_role_owns_tables(client):
    owners = {
        r[0] for r in client.execute("SELECT DISTINCT tableowner FROM pg_tables WHERE schemaname = 'roar'").fetchall()
    }
    assert owners == {"roar_owner"}


def test_the_learners_in_place_update_of_a_prediction_skips_only_the_validation_it_already_passed(learner):
    """Migration 0012: such an update is not re-validated; every other learner update still is."""
    run = new_run(learner)
    learner.execute(
        "INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run) "
        "VALUES ('cut', 'banana', true, 0.8, 'predicted', %s)",
        (run,),
    )
    learner.execute("UPDATE roar.action_object SET confidence = 0.7, relation = false, model_run = %s "
                    "WHERE object = 'banana'", (run,))  # fmt: skip
    assert learner.execute("SELECT relation, confidence, source FROM roar.action_object").fetchone() == (
        False, pytest.approx(0.7), "predicted")  # fmt: skip
    triggers = {
        name: when
        for name, when in learner.execute(
            "SELECT tgname, pg_get_triggerdef(oid) FROM pg_trigger WHERE tgrelid = 'roar.action_object'::regclass "
            "AND tgname LIKE 'action_object_validate%'"
        )
    }
    assert set(triggers) == {"action_object_validate", "action_object_validate_update",
                             "action_object_validate_prediction_clash"}  # fmt: skip
    assert "roar_learner" in triggers["action_object_validate_update"]
    # the learner turning a row into an observation, or moving it, is still validated and refused
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="roar_learner writes predictions only"):
        learner.execute("UPDATE roar.action_object SET source = 'observed', model_run = NULL WHERE object = 'banana'")
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match="unknown action"):
        learner.execute("UPDATE roar.action_object SET action = 'juggle' WHERE object = 'banana'")
    # and ranges are table constraints, so a bad confidence is refused on the fast path too
    with pytest.raises(psycopg.errors.CheckViolation):
        learner.execute("UPDATE roar.action_object SET confidence = 2 WHERE object = 'banana'")
