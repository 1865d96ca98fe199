"""KnowledgePropagation: known answers on planted matrices, the estimator contract, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from roar.learners import KnowledgePropagation
from roar.learners.datasets import make_stacking_matrix

EFFECTS = np.array(["piled-up", "inserted-in", "tumbled-over"])


def planted(n_rows=30, n_cols=24, seed=0):
    """Rows from 3 latent classes, columns from 3; the category is a function of the two classes."""
    rng = np.random.default_rng(seed)
    row_class = rng.integers(0, 3, n_rows)
    col_class = rng.integers(0, 3, n_cols)
    table = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])
    rows = [f"r{i}" for i in range(n_rows)]
    cols = [f"c{j}" for j in range(n_cols)]
    cells = np.array([(rows[i], cols[j]) for i in range(n_rows) for j in range(n_cols)], dtype=object)
    labels = EFFECTS[table[row_class][:, col_class].ravel()]
    return cells, labels, rng


def split(n, fraction, rng):
    order = rng.permutation(n)
    cut = int(fraction * n)
    return order[:cut], order[cut:]


def test_noiseless_planted_matrix_is_recovered_from_relations_alone():
    cells, labels, rng = planted()
    train, test = split(len(cells), 0.3, rng)
    model = KnowledgePropagation(random_state=0).fit(cells[train], labels[train])
    assert (model.predict(cells[test]) == labels[test]).mean() >= 0.97


@pytest.mark.parametrize("coupling", ["tensor", "poly"])
def test_both_couplings_learn_the_planted_matrix(coupling):
    cells, labels, rng = planted(40, 40, seed=1)
    train, test = split(len(cells), 0.4, rng)
    model = KnowledgePropagation(coupling=coupling, symmetric=True, random_state=0).fit(cells[train], labels[train])
    assert model.coupling_ == coupling
    assert (model.predict(cells[test]) == labels[test]).mean() >= 0.9


def test_poly_coupling_respects_the_shared_slack_per_column():
    cells, labels, rng = planted(20, 20, seed=2)
    train, _ = split(len(cells), 0.5, rng)
    model = KnowledgePropagation(coupling="poly", C=0.5, calibrate=False).fit(cells[train], labels[train])
    for fitted in model._models[0]:
        sums = np.bincount(fitted.cols, weights=fitted.alpha)
        assert sums.max() <= 0.5 + 1e-9


def test_confidence_is_lower_on_ambiguous_cells():
    cells, labels, _ = planted(30, 24, seed=3)
    # make row r0 ambiguous: half of its cells follow row class 0's pattern, half another class's
    labels = labels.copy()
    r0 = np.flatnonzero(cells[:, 0] == "r0")
    labels[r0[::2]] = EFFECTS[(np.searchsorted(EFFECTS, labels[r0[::2]]) + 1) % 3]
    observed = np.ones(len(cells), dtype=bool)
    observed[r0[::3]] = False  # a third of r0 is missing
    clear_row = np.flatnonzero(cells[:, 0] == "r1")
    observed[clear_row[::3]] = False
    model = KnowledgePropagation(random_state=0).fit(cells[observed], labels[observed])
    ambiguous = model.confidence(cells[r0[::3]]).mean()
    clear = model.confidence(cells[clear_row[::3]]).mean()
    assert ambiguous < clear


def test_cold_start_objects_are_predicted_from_side_features():
    data = make_stacking_matrix(60, noise=0.0, random_state=4)
    n = len(data.objects)
    pairs = data.pairs()
    labels = data.effect.ravel()
    cold = {0, 1, 2, 3, 4}
    involves_cold = np.array([a in cold or b in cold for a, b in pairs])
    rng = np.random.default_rng(0)
    train = np.flatnonzero(~involves_cold & (rng.random(len(pairs)) < 0.2))
    features = {i: data.basic_features[i] for i in range(n)}
    model = KnowledgePropagation(random_state=0).fit(pairs[train], labels[train], features, features)
    test = np.flatnonzero(involves_cold)
    accuracy = (model.predict(pairs[test]) == labels[test]).mean()
    values, counts = np.unique(labels[train], return_counts=True)
    most_frequent = (labels[test] == values[np.argmax(counts)]).mean()
    assert accuracy > most_frequent + 0.1


def test_estimator_contract():
    cells, labels, rng = planted(15, 15, seed=5)
    train, test = split(len(cells), 0.5, rng)
    model = KnowledgePropagation(C=2.0, random_state=7)
    assert model.get_params()["C"] == 2.0
    assert model.set_params(C=1.5) is model and model.C == 1.5
    with pytest.raises(NotFittedError):
        model.predict(cells[test])
    assert model.fit(cells[train], labels[train]) is model
    assert list(model.classes_) == sorted(set(labels[train]))
    proba = model.predict_proba(cells[test])
    assert proba.shape == (len(test), len(model.classes_))
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(model.classes_[proba.argmax(axis=1)], model.predict(cells[test]))
    confidence = model.confidence(cells[test])
    np.testing.assert_allclose(confidence, proba.max(axis=1))  # the probability of being right
    again = clone(model).fit(cells[train], labels[train])
    np.testing.assert_array_equal(again.predict_proba(cells[test]), proba)  # deterministic
    assert not hasattr(clone(model), "classes_")


def test_boolean_categories_and_integer_entities():
    X = np.array([(i, j) for i in range(10) for j in range(6)], dtype=object)
    y = np.array([(i % 2 == 0) == (j < 3) for i in range(10) for j in range(6)])
    train, test = split(len(X), 0.6, np.random.default_rng(0))
    model = KnowledgePropagation(random_state=0).fit(X[train], y[train])
    assert model.classes_.dtype == bool
    assert (model.predict(X[test]) == y[test]).mean() >= 0.9


def test_suggest_ranks_untried_pairs_by_confidence():
    cells, labels, rng = planted(12, 10, seed=6)
    train, _ = split(len(cells), 0.3, rng)
    model = KnowledgePropagation(random_state=0).fit(cells[train], labels[train])
    tried = {tuple(p) for p in cells[train]}
    picks = model.suggest(5)
    assert len(picks) == 5 and not tried & set(picks)
    pool = model.untried_pairs()
    assert len(pool) == 12 * 10 - len(tried)
    confidence = model.confidence(np.array(pool, dtype=object))
    assert model.confidence(np.array(picks, dtype=object)).max() <= np.sort(confidence)[4] + 1e-12
    some = pool[:7]
    assert set(model.suggest(3, candidates=some)) <= set(some)
    diverse = model.suggest(5, diversity=5.0)
    assert len(set(diverse)) == 5 and len({r for r, _ in diverse}) >= len({r for r, _ in picks})
    with pytest.raises(ValueError, match="positive integer"):
        model.suggest(0)


def test_warm_start_refit_matches_a_cold_fit():
    cells, labels, rng = planted(25, 25, seed=8)
    order = rng.permutation(len(cells))
    first, more = order[:150], order[:180]
    warm = KnowledgePropagation(warm_start=True, calibrate=False, tol=1e-4, random_state=0)
    warm.fit(cells[first], labels[first])
    warm.fit(cells[more], labels[more])
    cold = KnowledgePropagation(calibrate=False, tol=1e-4, random_state=0).fit(cells[more], labels[more])
    rest = order[180:]
    assert (warm.predict(cells[rest]) == cold.predict(cells[rest])).mean() >= 0.98
    np.testing.assert_allclose(warm.decision_function(cells[rest]), cold.decision_function(cells[rest]), atol=0.05)


@pytest.mark.parametrize(
    ("X", "y", "message"),
    [
        (np.empty((0, 2)), [], "empty"),
        ([("a", "b"), ("a", None)], ["x", "y"], "None or NaN"),
        ([("a", "b"), ("a", "c")], ["x"], "2 pairs but y has 1"),
        ([("a", "b", "c")], ["x"], r"\(n, 2\)"),
        ([("a", "b"), ("a", "c")], ["x", float("nan")], "None or NaN"),
    ],
)
def test_bad_training_input_raises_value_error(X, y, message):
    with pytest.raises(ValueError, match=message):
        KnowledgePropagation().fit(X, y)


def test_bad_features_params_and_unknown_entities():
    X, y = [("a", "x"), ("b", "y"), ("a", "y")], ["p", "q", "p"]
    with pytest.raises(ValueError, match="NaN or infinity"):
        KnowledgePropagation().fit(X, y, row_features={"a": [1.0, np.nan]})
    with pytest.raises(ValueError, match="differ in length"):
        KnowledgePropagation().fit(X, y, row_features={"a": [1.0], "b": [1.0, 2.0]})
    with pytest.raises(ValueError, match="coupling"):
        KnowledgePropagation(coupling="magic").fit(X, y)
    model = KnowledgePropagation().fit(X, y)
    # an entity never seen is answered with the category frequencies, not an error
    np.testing.assert_allclose(model.predict_proba([("zebra", "x"), ("a", "q")]), [model.class_prior_] * 2)
