"""Correcting and confirming predictions from SQL: one provenance rule for every knowledge table (0006)."""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect
from roar.db.importer import import_records
from roar.worker.loop import Worker


@pytest.fixture
def client(db):
    with connect(db, "client", autocommit=True) as conn:
        yield conn


def predict(settings, table: str, columns: str, values: tuple) -> int:
    """One predicted row, written as the learner writes them; returns its model run."""
    with connect(settings, "learner") as conn:
        run = conn.execute(
            "INSERT INTO roar.model_run (table_name, learner, status) VALUES (%s, 'test', 'finished') RETURNING id",
            (f"roar.{table}",),
        ).fetchone()[0]
        marks = ", ".join(["%s"] * (len(values) + 1))
        conn.execute(f"INSERT INTO roar.{table} ({columns}, source, model_run) VALUES ({marks}, %s)",
                     (*values, "predicted", run))  # fmt: skip
        conn.commit()
    return run


ZUCCHINI = "action = 'cut' AND role IS NULL AND object = 'zucchini'"


@pytest.fixture
def zucchini(db, client):
    """cut/–/zucchini predicted true at 0.5, as `roar seed` + `roar worker --once` used to leave it."""
    predict(db, "action_object", "action, object, relation, confidence", ("cut", "zucchini", True, 0.5))
    return client


def row(client, where: str = ZUCCHINI, table: str = "action_object", value: str = "relation"):
    return client.execute(f"SELECT {value}, confidence, source, model_run FROM roar.{table} WHERE {where}").fetchall()


def affordance(client):
    return client.execute(f"SELECT relation, p_true, provenance FROM roar.affordance WHERE {ZUCCHINI}").fetchone()


def test_the_obvious_correction_is_accepted(zucchini):
    zucchini.execute(
        f"UPDATE roar.action_object SET relation = false, confidence = 0.99, source = 'observed' "
        f"WHERE {ZUCCHINI} AND source = 'predicted'"
    )
    assert row(zucchini) == [(False, pytest.approx(0.99), "observed", None)]
    relation, p_true, provenance = affordance(zucchini)
    assert (relation, provenance) == (False, "observed") and p_true == pytest.approx(0.01)


def test_a_correction_without_a_confidence_is_certain(zucchini):
    zucchini.execute(f"UPDATE roar.action_object SET relation = false WHERE {ZUCCHINI}")
    assert row(zucchini) == [(False, 1.0, "observed", None)]
    assert affordance(zucchini) == (False, 0.0, "observed")


def test_a_confirmation_sets_the_source(zucchini):
    zucchini.execute(f"UPDATE roar.action_object SET source = 'observed' WHERE {ZUCCHINI}")
    assert row(zucchini) == [(True, 1.0, "observed", None)]


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("confidence = confidence", "changes neither the value nor the source"),
        ("confidence = 0.99", "changes neither the value nor the source"),
        ("model_run = model_run + 1", "only roar_learner may write model_run"),
    ],
)
def test_an_update_that_neither_corrects_nor_confirms_is_refused(zucchini, assignment, message):
    before = row(zucchini)
    with pytest.raises(psycopg.Error, match=message) as refused:
        zucchini.execute(f"UPDATE roar.action_object SET {assignment} WHERE source = 'predicted'")
    assert "SET source = 'observed'" in (refused.value.diag.message_hint or "") or "model_run" in message
    assert row(zucchini) == before


def test_deleting_a_prediction_is_recorded_so_the_cell_is_predicted_again(zucchini):
    zucchini.execute(f"DELETE FROM roar.action_object WHERE {ZUCCHINI}")
    recorded = zucchini.execute(
        "SELECT op, keys->>'object' FROM roar.change WHERE table_name = 'roar.action_object'"
    ).fetchall()
    assert recorded == [("DELETE", "zucchini")]


def test_later_refits_never_overwrite_a_correction(db, client):
    import_records(client, [{"action": "cut", "object": o, "relation": r} for o, r in
                            [("cucumber", True), ("banana", True), ("carrot", True), ("spoon", False), ("bowl", False)]]
                   + [{"action": "drop", "object": o, "relation": True} for o in ("cucumber", "spoon", "zucchini")],
                   "action_object")  # fmt: skip
    Worker(db, once=True).run()
    assert row(client)[0][2] == "predicted"  # zucchini/cut: a prediction the user now corrects
    client.execute(f"UPDATE roar.action_object SET relation = NOT relation WHERE {ZUCCHINI}")
    corrected = row(client)
    import_records(client, [{"action": "drop", "object": "board", "relation": False}], "action_object")
    Worker(db, once=True).run()
    assert row(client) == corrected


def test_features_and_interactions_follow_the_same_rule(db, client):
    predict(db, "object_feature", "object, feature, value, confidence", ("cup", "height", 0.1, 0.6))
    predict(db, "interaction", "action, object, other_object, effect, confidence",
            ("stack", "cup", "ball", "inserted-in", 0.7))  # fmt: skip
    with pytest.raises(psycopg.Error, match="changes neither"):
        client.execute("UPDATE roar.object_feature SET confidence = 0.9 WHERE object = 'cup'")
    with pytest.raises(psycopg.Error, match="changes neither"):
        client.execute("UPDATE roar.interaction SET details = '{}' WHERE object = 'cup'")
    client.execute("UPDATE roar.object_feature SET value = 0.12 WHERE object = 'cup'")
    client.execute("UPDATE roar.interaction SET effect = 'tumbled-over' WHERE object = 'cup'")
    assert row(client, "object = 'cup'", "object_feature", "value") == [(0.12, 1.0, "observed", None)]
    assert row(client, "object = 'cup'", "interaction", "effect") == [("tumbled-over", 1.0, "observed", None)]


def test_the_seed_reports_table_accepts_update_and_delete(zucchini):
    with pytest.raises(psycopg.Error, match="leaves the predicted score"):
        zucchini.execute("UPDATE public.object_action SET score = score WHERE object = 'zucchini'")
    zucchini.execute("UPDATE public.object_action SET score = 0.1 WHERE object = 'zucchini' AND action = 'cut'")
    relation, p_true, provenance = affordance(zucchini)
    assert (relation, provenance) == (False, "observed") and p_true == pytest.approx(0.1)
    zucchini.execute("DELETE FROM public.object_action WHERE object = 'zucchini'")
    assert zucchini.execute("SELECT count(*) FROM roar.action_object").fetchone() == (0,)
    ops = zucchini.execute("SELECT DISTINCT op FROM roar.change ORDER BY op").fetchall()
    assert ops == [("DELETE",), ("INSERT",)]


def test_a_null_request_never_erases_an_observation(client):
    import_records(client, [{"action": "cut", "role": "with", "object": "spoon", "relation": False}], "action_object")
    import_records(client, [{"action": "cut", "role": "with", "object": "spoon", "relation": None}], "action_object")
    assert row(client, "object = 'spoon'") == [(False, None, "observed", None)]


def test_a_tie_between_observations_goes_to_the_newest(client):
    client.execute("INSERT INTO roar.action_object (action, object, relation, confidence, source) "
                   "VALUES ('cut', 'zucchini', true, 0.5, 'mined')")  # fmt: skip
    assert affordance(client)[0] is True
    client.execute("INSERT INTO roar.action_object (action, object, relation, confidence) "
                   "VALUES ('cut', 'zucchini', false, 0.5)")  # fmt: skip
    assert affordance(client) == (False, 0.5, "observed")


WIDE = (
    "CREATE TABLE public.object_object_feature (object text PRIMARY KEY, cutable boolean, rollable boolean, "
    "main_color text, edible boolean)",
    "INSERT INTO public.object_object_feature VALUES ('ball', false, true, 'red', false), "
    "('cucumber', true, true, 'green', true), ('box', false, false, 'brown', false), "
    "('apple', true, true, 'red', true), ('knife', false, false, 'grey', false), "
    "('banana', true, false, 'yellow', true), ('carrot', true, NULL, 'orange', true)",
    "SELECT roar.watch('public.object_object_feature')",
)
CARROT = '{"object": "carrot"}'


def predicted_cells(client) -> list[tuple]:
    return client.execute("SELECT row_key->>'object', column_name FROM roar.predicted_cell").fetchall()


def test_watched_tables_follow_the_same_rule(db, client):
    for statement in WIDE:
        client.execute(statement)
    Worker(db, once=True).run()
    assert predicted_cells(client) == [("carrot", "rollable")]
    # an update that writes the value back cannot be told from no update: the cell stays a prediction
    client.execute("UPDATE object_object_feature SET rollable = rollable WHERE object = 'carrot'")
    Worker(db, once=True).run()
    assert predicted_cells(client) == [("carrot", "rollable")]
    # confirming makes it an observation, and the refits leave it alone
    assert client.execute("SELECT roar.confirm_cell('object_object_feature', %s, 'rollable')", (CARROT,)).fetchone()[0]
    confirmed = client.execute("SELECT rollable FROM object_object_feature WHERE object = 'carrot'").fetchone()
    Worker(db, once=True).run()
    assert predicted_cells(client) == []
    assert client.execute("SELECT rollable FROM object_object_feature WHERE object = 'carrot'").fetchone() == confirmed
    assert client.execute("SELECT roar.confirm_cell('object_object_feature', %s, 'rollable')", (CARROT,)).fetchone() \
        == (False,)  # fmt: skip


def test_a_deleted_row_of_a_watched_table_forgets_its_predictions(db, client):
    for statement in WIDE:
        client.execute(statement)
    Worker(db, once=True).run()
    (guess,) = client.execute("SELECT rollable FROM object_object_feature WHERE object = 'carrot'").fetchone()
    client.execute("DELETE FROM object_object_feature WHERE object = 'carrot'")
    client.execute("INSERT INTO object_object_feature VALUES ('carrot', true, %s, 'orange', true)", (guess,))
    Worker(db, once=True).run()
    assert predicted_cells(client) == []  # the re-inserted value is the user's, not ROAR's
