"""Knowledge that carries: an object nobody observed is predicted from its categories, through the worker."""

from __future__ import annotations

from roar.db import categories
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.worker.loop import Worker

VEGETABLES = ("carrot", "cucumber", "zucchini", "potato", "leek", "radish")
TOOLS = ("knife", "spoon", "fork", "ladle", "whisk", "spatula")


def test_a_courgette_nobody_observed_gets_its_categorys_answer_with_the_confidence_it_earns(db):
    with connect(db, "client") as conn:
        rows = [{"action": "cut", "object": o, "relation": o in VEGETABLES} for o in VEGETABLES + TOOLS]
        rows += [{"action": "stir", "role": "with", "object": o, "relation": o in TOOLS} for o in VEGETABLES + TOOLS]
        import_records(conn, rows, "action_object", "observed")
        for o in VEGETABLES:
            categories.add_fact(conn, o, "vegetable")
        for o in TOOLS:
            categories.add_fact(conn, o, "kitchen utensil")
        categories.add_fact(conn, "courgette", "vegetable")  # the only thing ROAR knows of it
        categories.add_fact(conn, "cleaver", "kitchen utensil")
        conn.execute("INSERT INTO roar.action_object (action, object) VALUES ('cut', 'courgette'), ('cut', 'cleaver')")
        conn.commit()
    assert Worker(db, once=True).run() == 0
    with connect(db, "client") as conn:
        answers = dict(((o, a), (r, c)) for o, a, r, c in conn.execute(
            "SELECT object, action || coalesce('/' || role, ''), relation, confidence FROM roar.affordance "
            "WHERE object IN ('courgette', 'cleaver')").fetchall())  # fmt: skip
        learner = conn.execute("SELECT learner FROM roar.model_run WHERE table_name = 'roar.action_object' "
                               "AND status = 'finished' ORDER BY id DESC LIMIT 1").fetchone()[0]  # fmt: skip
    assert answers[("courgette", "cut")][0] is True and answers[("courgette", "cut")][1] >= 0.7, (answers, learner)
    assert answers[("cleaver", "cut")][0] is False and answers[("cleaver", "cut")][1] >= 0.7, (answers, learner)
    assert answers[("courgette", "stir/with")][0] is False and answers[("cleaver", "stir/with")][0] is True


def test_a_role_that_takes_tools_is_predicted_for_tools_only(db):
    with connect(db, "client") as conn:
        rows = [{"action": "cut", "role": "with", "object": o, "relation": o == "knife"} for o in TOOLS]
        rows += [{"action": "cut", "object": o, "relation": True} for o in VEGETABLES]
        import_records(conn, rows, "action_object", "observed")
        for o in TOOLS:
            categories.add_fact(conn, o, "kitchen utensil")
        categories.set_role_category(conn, "cut", "with", "kitchen utensil")
        conn.commit()
    assert Worker(db, once=True).run() == 0
    with connect(db, "client") as conn:
        with_cells = {
            o
            for (o,) in conn.execute(
                "SELECT object FROM roar.action_object WHERE action = 'cut' AND role = 'with' AND source = 'predicted'"
            )
        }
        suggested = conn.execute(
            "SELECT count(*) FROM roar.suggestion s WHERE s.cell->>'role' = 'with' AND s.cell->>'object' = ANY(%s)",
            (list(VEGETABLES),),
        ).fetchone()[0]
    assert not with_cells & set(VEGETABLES) and suggested == 0  # no carrot-with cell, predicted or suggested
