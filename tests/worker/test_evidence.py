"""What stands behind a prediction, and what its confidence promises: strata, one-sided sources, small tables."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from roar.worker import engine, refit, wide
from roar.worker.candidates import Cells
from roar.worker.evidence import Context, Evidence, one_sided_claims, value_shares


def test_strata_tell_ordinary_unanimous_one_sided_and_unseen_cells_apart():
    X = np.array([("a", "c1"), ("b", "c1"), ("a", "c2"), ("b", "c2"), ("a", "c3"), ("b", "c3")], dtype=object)
    y = np.array([True, False, True, True, True, True])
    sources = np.array(["observed", "observed", "observed", "observed", "mined", "mined"], dtype=object)
    context = Context.of(X, y, ({"z": np.ones(2)}, None), sources=sources)
    asked = np.array([("a", "c1"), ("a", "c2"), ("z", "c3"), ("z", "c1"), ("q", "c1")], dtype=object)
    assert context.strata(asked).tolist() == [Evidence.ORDINARY, Evidence.UNANIMOUS_COLUMN,
                                              Evidence.ONE_SIDED_SOURCE, Evidence.UNSEEN_WITH_FEATURES,
                                              Evidence.UNSEEN]  # fmt: skip


def test_a_column_only_positive_only_sources_saw_is_answered_from_where_sources_disagreed():
    """Web mining reports what affords an action, never what does not: its columns cannot judge themselves."""
    rows = [(f"board{i}", "cut/on", True, "mined") for i in range(20)]
    rows += [(o, "cut", o.startswith("tomato"), "observed") for o in ("tomato1", "tomato2", "spoon", "yogurt", "knife")]
    rows += [("tomato1", "cut", True, "mined"), ("cup", "cut", False, "observed")]
    X = np.array([(o, c) for o, c, _, _ in rows], dtype=object)
    y = np.array([v for _, _, v, _ in rows])
    sources = np.array([s for *_, s in rows], dtype=object)
    assert one_sided_claims(X, y, sources) == {"cut/on": True}
    shares = value_shares(X, y)
    assert shares[True] == pytest.approx((3 + 1) / (7 + 2))  # in "cut": 3 true of 7
    fit = refit.fit_relation_matrix([(o, c, v) for o, c, v, _ in rows], [("yogurt", "cut/on")], None, False,
                                    refit.Limits(), sources=list(sources))  # fmt: skip
    (yogurt,) = [p for p in fit.predictions if p[:2] == ("yogurt", "cut/on")]
    assert yogurt[2] is False and yogurt[3] == pytest.approx(1 - shares[True], abs=1e-6)
    assert fit.metrics["one_sided_sources"]["sources"] == ["mined"]
    assert fit.metrics["candidates"][fit.metrics["chosen"]]["unjudged_cells"] > 0  # held-out board cells: unjudged


def small_table(rng: np.random.Generator, dominant: float) -> tuple[list[tuple], list[tuple]]:
    cells = [(f"o{i}", f"c{j}") for i in range(8) for j in range(6)]
    effects = ["piled-up", "inserted-in", "covered", "tumbled-over", "nothing"]
    values = [effects[0] if rng.random() < dominant else effects[rng.integers(1, 5)] for _ in cells]
    order = rng.permutation(len(cells))
    observed = [(*cells[i], values[i]) for i in order[:23]]
    return observed, [(*cells[i], values[i]) for i in order[23:]]


def test_a_small_table_whose_observations_agree_is_confident_one_that_disagrees_is_not():
    rng = np.random.default_rng(5)
    agreeing, _ = small_table(rng, 0.9)
    fit = refit.fit_relation_matrix(agreeing, [], None, False, refit.Limits(suggestions=0))
    assert np.mean([p for *_, p in fit.predictions]) >= 0.75
    mixed, _ = small_table(rng, 0.2)
    fit = refit.fit_relation_matrix(mixed, [], None, False, refit.Limits(suggestions=0))
    assert np.mean([p for *_, p in fit.predictions]) < 0.5


def test_one_value_observed_is_the_rule_of_succession_not_a_coin():
    observed = [(f"o{i}", "roll", True) for i in range(8)]
    fit = refit.fit_relation_matrix(observed, [("x", "roll")], None, False, refit.Limits(), categories=2)
    assert fit.learner == "constant" and all(p == pytest.approx(9 / 10) for *_, p in fit.predictions)
    assert fit.metrics["reason_code"] == "one value"


def test_a_numeric_feature_with_one_observation_does_not_stop_the_table():
    """Issue 23, defect 3: one numeric observation made every refit of roar.object_feature fail."""
    values = np.array([[True, 0.3], [False, None], [True, None], [None, None], [False, None]] * 4, dtype=object)
    values[1:, 1] = None
    table = wide.WideTable(list(range(len(values))), ["round", "mass"], values, np.array([True, False]),
                           np.zeros(values.shape, dtype=bool))  # fmt: skip
    result = wide.refit_wide(table, refit.Limits())
    assert result.predictions and all(0.0 <= p[3] <= 1.0 for p in result.predictions)


def test_a_stop_is_honoured_between_folds_and_candidates():
    rng = np.random.default_rng(0)
    X = np.array([(f"o{i}", f"c{j}") for i in range(30) for j in range(30) if rng.random() < 0.3], dtype=object)
    cells = Cells(X, rng.choice(["a", "b"], len(X)))
    stopping = threading.Event()
    stopping.set()
    with pytest.raises(engine.Interrupted):
        engine.select(cells, stopping=stopping)


def test_a_typed_role_is_predicted_only_for_the_objects_it_takes():
    observed = [("knife", "cut/with", True), ("spoon", "cut/with", False), ("knife", "cut/", False),
                ("cucumber", "cut/", True), ("cucumber", "cut/with", False)]  # fmt: skip
    tools = {"knife", "spoon", "cleaver"}
    fit = refit.fit_relation_matrix(observed, [("cleaver", "cut/with"), ("pear", "cut/with")], None, False,
                                    refit.Limits(), admit=lambda o, c: c != "cut/with" or o in tools)  # fmt: skip
    with_cells = {o for o, c, *_ in fit.predictions if c == "cut/with"}
    assert "cleaver" in with_cells and "pear" not in with_cells


def test_an_object_known_only_by_its_categories_is_predicted():
    observed = [("cucumber", "cut", True), ("zucchini", "cut", True), ("knife", "cut", False), ("spoon", "cut", False),
                ("cucumber", "drop", True), ("knife", "drop", True)]  # fmt: skip
    vegetable, tool = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    features = {"cucumber": vegetable, "zucchini": vegetable, "courgette": vegetable, "knife": tool, "spoon": tool}
    fit = refit.fit_relation_matrix(observed, [], features, False, refit.Limits())
    (courgette,) = [p for p in fit.predictions if p[:2] == ("courgette", "cut")]
    assert courgette[2] is True
