"""The worker chooses each relation table's learner by cross-validation and records every candidate.

Two planted tables on a real PostgreSQL: one whose effects follow the
objects' latent classes (the features are noise: a relational learner must
win), one whose effects follow a feature threshold and whose objects are
seen too rarely for their relations to tell (a feature learner must win).
"""

from __future__ import annotations

import numpy as np
import pytest

from roar.db.connect import connect
from roar.db.importer import import_records
from roar.worker.candidates import relation
from roar.worker.loop import Worker

FEATURE_LEARNERS = {e.candidate.name for e in relation() if e.candidate.uses_features}


def load(settings, stack: list[tuple[str, str, str]], features: dict[str, list[float]]) -> None:
    with connect(settings, "client") as conn:
        records = [
            {"object": o, "feature": f"f{i}", "value": v} for o, vs in features.items() for i, v in enumerate(vs)
        ]
        import_records(conn, records, "object_feature", "sim")
        rows = [{"action": "stack", "object": b, "other_object": a, "effect": e} for b, a, e in stack]
        import_records(conn, rows, "interaction", "sim")
        conn.commit()


def last_stack_run(settings) -> tuple[str, dict]:
    with connect(settings, "client") as conn:
        learner, metrics = conn.execute(
            "SELECT learner, metrics FROM roar.model_run WHERE table_name = 'roar.interaction' "
            "AND status = 'finished' ORDER BY id DESC LIMIT 1"
        ).fetchone()
    return learner, metrics["stack"]


def check_recorded(metrics: dict) -> None:
    assert metrics["folds"]["seed"] == 0 and metrics["folds"]["k"] == 5
    for name, row in metrics["candidates"].items():
        assert {"accuracy", "log_loss", "ece"} <= set(row), name
    assert metrics["chosen"] in metrics["candidates"] and metrics["reason"]
    assert metrics["reliability"] and len(metrics["calibration"]["pooled"]) >= 2


@pytest.mark.slow  # a worker run with 5-fold selection over 7 candidates: ~10 s
def test_the_relational_learner_wins_on_a_latent_class_table(db):
    rng = np.random.default_rng(0)
    n, latent = 40, 6
    classes, rule = rng.integers(0, latent, n), rng.integers(0, 4, (latent, latent))
    names = [f"obj{i}" for i in range(n)]
    effects = np.array(["piled-up", "inserted-in", "covered", "tumbled-over"])
    stack = [
        (names[i], names[j], effects[rule[classes[i], classes[j]]])
        for i in range(n)
        for j in range(n)
        if i != j and rng.random() < 0.3
    ]
    load(db, stack, {name: rng.normal(size=3).tolist() for name in names})  # features carry nothing
    Worker(db, once=True).run()
    learner, metrics = last_stack_run(db)
    check_recorded(metrics)
    assert learner == metrics["chosen"]
    assert learner not in FEATURE_LEARNERS
    candidates = metrics["candidates"]
    assert candidates[learner]["accuracy"] >= candidates["feature SVC"]["accuracy"] + 0.2


@pytest.mark.slow
def test_the_feature_learner_wins_when_features_decide_and_relations_are_sparse(db):
    rng = np.random.default_rng(1)
    n = 70
    names = [f"obj{i}" for i in range(n)]
    width = rng.uniform(2.0, 12.0, n)
    stack = [
        (names[i], names[j], "tumbled-over" if width[j] > 1.3 * width[i] else "piled-up")
        for i in range(n)
        for j in range(n)
        if i != j and rng.random() < 0.05
    ]
    load(db, stack, {name: [width[i], rng.normal()] for i, name in enumerate(names)})
    Worker(db, once=True).run()
    learner, metrics = last_stack_run(db)
    check_recorded(metrics)
    assert learner in FEATURE_LEARNERS or set(metrics.get("stacked", {}).get("members", [])) & FEATURE_LEARNERS
    assert metrics["candidates"][learner]["accuracy"] >= metrics["candidates"]["factorization"]["accuracy"] + 0.1
    # the predicted cells carry the chosen model's calibrated confidence
    with connect(db, "client") as conn:
        low, high = conn.execute(
            "SELECT min(confidence), max(confidence) FROM roar.interaction WHERE source = 'predicted'"
        ).fetchone()
    assert 0.0 < low <= high <= 1.0
