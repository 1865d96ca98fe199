"""TaxonomyBackoff: a category's answer for an object nobody observed, sure as far as its members agree."""

from __future__ import annotations

import numpy as np
import pytest

from roar.learners.baselines import MarginalFrequency
from roar.learners.taxonomy import STRENGTHS, TaxonomyBackoff


def planted(seed: int, objects: int = 60, columns: int = 12, observed: float = 0.3):
    """A two-level taxonomy (4 kinds, 2 sub-kinds each) deciding each column's value, 10 % noise.

    Features are memberships [everything, kind..., sub-kind...]; a column's value is its kind's, flipped for
    one sub-kind of that kind.
    """
    rng = np.random.default_rng(seed)
    kind, sub = rng.integers(0, 4, objects), rng.integers(0, 2, objects)
    features = {}
    for o in range(objects):
        v = np.zeros(1 + 4 + 8)
        v[0], v[1 + kind[o]], v[5 + 2 * kind[o] + sub[o]] = 1.0, 1.0, 1.0
        features[f"o{o}"] = v
    by_kind = rng.random((columns, 4)) < 0.5
    flip = rng.integers(0, 2, (columns, 4))
    truth = {}
    for o in range(objects):
        for c in range(columns):
            value = bool(by_kind[c, kind[o]]) ^ bool(flip[c, kind[o]] == sub[o] and c % 3 == 0)
            truth[(f"o{o}", f"c{c}")] = value ^ bool(rng.random() < 0.1)
    cells = list(truth)
    rng.shuffle(cells)
    train_objects = {f"o{o}" for o in range(objects) if o % 5}  # every fifth object never observed
    train = [cell for cell in cells if cell[0] in train_objects][: int(observed * len(cells))]
    test = [cell for cell in cells if cell[0] not in train_objects]
    return features, train, test, truth


def as_arrays(cells, truth):
    return np.array(cells, dtype=object), np.array([truth[c] for c in cells])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_it_beats_the_marginals_on_objects_nobody_observed(seed):
    features, train, test, truth = planted(seed)
    X, y = as_arrays(train, truth)
    Xt, yt = as_arrays(test, truth)
    ours = TaxonomyBackoff().fit(X, y, row_features=features)
    plain = MarginalFrequency().fit(X, y)

    def log_loss(model):
        proba = model.predict_proba(Xt)
        return -np.log(proba[np.arange(len(yt)), np.searchsorted(model.classes_, yt)]).mean()

    assert (ours.predict(Xt) == yt).mean() >= (plain.predict(Xt) == yt).mean() + 0.1
    assert log_loss(ours) < log_loss(plain) - 0.05


def test_its_leave_one_out_is_exact():
    """The strength is chosen on leave-one-out estimates: each must equal a refit without that cell."""
    features, train, _, truth = planted(3, objects=20, columns=4)
    X, y = as_arrays(train, truth)
    model = TaxonomyBackoff(strength=1.5).fit(X, y, row_features=features)
    own = np.eye(len(model.classes_))[np.searchsorted(model.classes_, y)]
    fast = model._proba(X, 1.5, own)
    for i in range(0, len(X), 7):
        keep = np.arange(len(X)) != i
        refit = TaxonomyBackoff(strength=1.5).fit(X[keep], y[keep], row_features=features)
        if set(refit.classes_) == set(model.classes_):
            np.testing.assert_allclose(refit.predict_proba(X[i : i + 1])[0], fast[i], rtol=1e-9)


def test_the_strength_is_chosen_from_its_grid():
    features, train, _, truth = planted(4)
    X, y = as_arrays(train, truth)
    assert TaxonomyBackoff().fit(X, y, row_features=features).strength_ in STRENGTHS


def test_an_object_without_categories_gets_its_columns_smoothed_frequencies():
    X = np.array([("a", "cut"), ("b", "cut"), ("c", "cut"), ("a", "pour")], dtype=object)
    y = np.array([True, True, False, False])
    model = TaxonomyBackoff(strength=1.0).fit(X, y, row_features={"a": np.array([1.0])})
    proba = model.predict_proba(np.array([("stranger", "cut")], dtype=object))[0]
    prior = np.array([0.5, 0.5])  # two False, two True in the table
    np.testing.assert_allclose(proba, (np.array([1.0, 2.0]) + prior) / 4.0)


def test_it_answers_a_column_it_never_saw_with_the_table_and_the_category():
    features = {"carrot": np.array([1.0, 0.0]), "knife": np.array([0.0, 1.0])}
    X = np.array([("carrot", "cut"), ("knife", "cut")], dtype=object)
    model = TaxonomyBackoff().fit(X, [True, False], row_features=features)
    proba = model.predict_proba(np.array([("carrot", "pour")], dtype=object))
    assert proba.shape == (1, 2) and np.all(np.isfinite(proba)) and abs(proba.sum() - 1) < 1e-9
