"""Above the prediction cap, roar.action_object keeps rows for what was asked and serves the rest from factors.

A planted two-category affordance matrix on a real PostgreSQL, a real
worker (in this process, so its fitted model can be compared), the real
REST app: a cell with no row is answered by roar.affordance, by
roar.predict_affordance and by the API, from the stored factorisation, with
the learner's own probability.
"""

from __future__ import annotations

import numpy as np
import pytest
from starlette.testclient import TestClient

from roar.api.app import create_app
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.settings import Settings
from roar.worker import refit
from roar.worker.candidates import Cells
from roar.worker.loop import Worker

COLUMNS = [("cut", "with"), ("cut", "on"), ("cut", None), ("chop", "with"), ("drop", "from"), ("drop", "into"),
           ("pick place", None), ("pick place", "to"), ("pour", "into"), ("pour", None), ("stir", "with"),
           ("stir", None)]  # fmt: skip
TABLE = "roar.action_object"


def planted(n_objects: int = 80, fraction: float = 0.35, seed: int = 0):
    """(observed records, every cell's truth): objects and columns in 3 latent classes decide true or false."""
    rng = np.random.default_rng(seed)
    lo, lc, rule = rng.integers(0, 3, n_objects), rng.integers(0, 3, len(COLUMNS)), rng.random((3, 3)) < 0.5
    truth = {(f"thing{i}", a, r): bool(rule[lo[i], lc[j]]) for i in range(n_objects) for j, (a, r) in
             enumerate(COLUMNS)}  # fmt: skip
    seen = [cell for cell in truth if rng.random() < fraction]
    records = [{"object": o, "action": a, "role": r, "relation": truth[(o, a, r)]} for o, a, r in seen]
    return records, truth


def served_settings(db: Settings) -> Settings:
    return db.model_copy(update={"prediction_cap": 100, "prediction_hot_cells": 0, "suggestion_count": 10})


def run_worker(settings: Settings) -> Worker:
    worker = Worker(settings, once=True)
    assert worker.run() == 0
    return worker


def learner_proba(worker: Worker, settings: Settings, cells: list[tuple[str, str, str | None]]) -> np.ndarray:
    """The served model's own predict_proba for (object, action, role) cells."""
    with connect(settings, "client") as conn:
        rows = conn.execute(
            "SELECT object, action, role, relation FROM roar.affordance_stored WHERE provenance = 'observed'"
        ).fetchall()
    X = np.array([(o, f"{a}{refit.SEP}{r or ''}") for o, a, r, _ in rows], dtype=object)
    y = np.array([rel for *_, rel in rows])
    served = worker.models[TABLE][None].serving(Cells(X, y))
    asked = np.array([(o, f"{a}{refit.SEP}{r or ''}") for o, a, r in cells], dtype=object)
    return served.predict_proba(asked)


@pytest.fixture
def served(db):
    records, truth = planted()
    with connect(db, "client") as conn:
        import_records(conn, records, "action_object", "observed")
        conn.commit()
    settings = served_settings(db)
    return settings, run_worker(settings), truth


def test_cells_without_rows_are_answered_from_the_stored_factors_with_the_learners_probability(served):
    settings, worker, truth = served
    with connect(settings, "client") as conn:
        stored = conn.execute(
            "SELECT count(*) FILTER (WHERE source = 'predicted'), count(*) FROM roar.action_object"
        ).fetchone()
        model_run, factors = conn.execute(
            "SELECT model_run, (SELECT count(*) FROM roar.affordance_object_factor) FROM roar.affordance_model"
        ).fetchone()
        answers = conn.execute(
            "SELECT a.object, a.action, a.role, a.relation, a.confidence, a.p_true, a.provenance, a.model_run "
            "FROM roar.affordance a WHERE NOT EXISTS (SELECT 1 FROM roar.action_object o WHERE o.object = a.object "
            "AND o.action = a.action AND o.role IS NOT DISTINCT FROM a.role) ORDER BY 1, 2, 3 NULLS FIRST"
        ).fetchall()
        one = answers[0]
        function = conn.execute("SELECT * FROM roar.predict_affordance(%s, %s, %s)", one[:3]).fetchone()
    assert stored[0] <= 10  # the suggestions only: everything else is served
    assert factors == 80 and len(answers) == len(truth) - stored[1]
    proba = learner_proba(worker, settings, [a[:3] for a in answers])
    p_true = np.array([a[5] for a in answers])
    np.testing.assert_allclose(p_true, proba[:, 1], atol=1e-6)  # real columns: float4
    assert all(
        a[3] == (p > 0.5) and a[6] == "predicted" and a[7] == model_run
        for a, p in zip(answers, proba[:, 1], strict=True)
    )
    assert function == (one[3], one[4], model_run)
    accuracy = np.mean([a[3] == truth[a[:3]] for a in answers])
    assert accuracy > 0.85  # the planted structure is learned, not only stored


def test_the_rest_api_answers_from_the_same_store(served):
    settings, _, _ = served
    with connect(settings, "client") as conn:
        obj, action, role, p_true = conn.execute(
            "SELECT s.object, s.action, s.role, s.p_true FROM roar.affordance_served s WHERE NOT EXISTS (SELECT 1 "
            "FROM roar.action_object o WHERE o.object = s.object AND o.action = s.action AND o.role IS NOT DISTINCT "
            "FROM s.role) ORDER BY s.confidence DESC LIMIT 1"
        ).fetchone()
    with TestClient(create_app(settings)) as http:
        listed = http.get("/v1/affordances", params={"object": obj, "limit": 1000}).json()
        ranked = http.post("/v1/replacements", json={"missing": "nothing-like-it", "candidates": [obj],
                                                      "required": [{"action": action, "role": role}],
                                                      "min_confidence": 0.0}).json()  # fmt: skip
    mine = [a for a in listed if a["action"] == action and a["role"] == role]
    assert mine and mine[0]["provenance"] == "predicted" and mine[0]["p_true"] == pytest.approx(p_true, abs=1e-6)
    assert ranked["replacements"][0]["object"] == obj
    assert ranked["replacements"][0]["probability"] == pytest.approx(p_true, abs=1e-6)


def test_a_few_new_observations_rewrite_only_the_factors_they_touch(served):
    settings, worker, truth = served
    with connect(settings, "client") as conn:
        unseen = conn.execute(
            "SELECT s.object, s.action, s.role FROM roar.affordance_served s WHERE NOT EXISTS (SELECT 1 FROM "
            "roar.action_object o WHERE o.object = s.object AND o.action = s.action AND o.role IS NOT DISTINCT "
            "FROM s.role) AND s.object IN ('thing1', 'thing2') LIMIT 3"
        ).fetchall()
        records = [{"object": o, "action": a, "role": r, "relation": truth[(o, a, r)]} for o, a, r in unseen]
        import_records(conn, records, "action_object", "observed")
        conn.commit()
    worker.run()
    with connect(settings, "client") as conn:
        served_run, updates, metrics = conn.execute(
            "SELECT m.model_run, m.updates, r.metrics FROM roar.affordance_model m "
            "JOIN roar.model_run r ON r.id = m.model_run"
        ).fetchone()
        last = conn.execute("SELECT max(id) FROM roar.model_run WHERE table_name = %s", (TABLE,)).fetchone()[0]
    assert served_run == last and updates == 1
    touched = metrics["served"]["factor_rows_written"]
    assert 0 < touched <= 2 + len({(a, r) for _, a, r in unseen})  # two objects and their columns, of 92 rows
