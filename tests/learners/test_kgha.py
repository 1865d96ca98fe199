"""KGHA: recovers planted classes, fills every hole of a mixed table, the contract, bad input."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from sklearn.cluster import KMeans
from sklearn.exceptions import NotFittedError
from sklearn.metrics import adjusted_rand_score

from roar.learners import KGHA
from roar.learners.datasets import make_latent_class_table


def missing(table):
    return np.array([[v is None for v in row] for row in table])


def test_recovers_planted_classes_on_a_noiseless_table():
    data = make_latent_class_table(n_objects=120, missing=0.2, noise=0.0, random_state=0)
    model = KGHA(random_state=0).fit(data.table)
    labels = KMeans(5, n_init=10, random_state=0).fit_predict(model.object_scores_)
    assert adjusted_rand_score(data.classes, labels) == 1.0
    filled, confidence = model.complete()
    holes = missing(data.table)
    categorical_holes = holes & data.categorical[None, :]
    assert all(filled[i, j] == data.complete[i, j] for i, j in np.argwhere(categorical_holes))
    errors = [abs(float(filled[i, j]) - float(data.complete[i, j])) for i, j in np.argwhere(holes & ~data.categorical)]
    assert max(errors) < 0.05
    assert np.all(np.isnan(confidence[~holes])) and np.all(np.isfinite(confidence[holes]))


def test_default_categorical_columns_are_the_non_numeric_ones_and_booleans():
    table = pd.DataFrame(
        {
            "object": ["carrot", "cucumber", "banana", "knife", "apple", "board"],
            "cutable": [True, True, True, False, True, False],
            "rollable": [None, True, False, False, True, False],
            "main_color": ["orange", "green", "yellow", "grey", None, "brown"],
            "edible": [True, True, True, False, True, None],
            "length": [18.0, 25.0, 19.0, 21.0, np.nan, 40.0],
        }
    ).set_index("object")
    model = KGHA(n_components=2).fit(table)
    assert list(model.categorical_) == [True, True, True, True, False]
    filled, confidence = model.complete()
    assert filled[0, 1] in (True, False)  # the seed's carrot gets its rollable
    assert isinstance(filled[4, 4], float)
    assert 0 <= confidence[0, 1] <= 1 and np.isnan(confidence[0, 0])


def test_categorical_argument_by_name_or_index():
    data = make_latent_class_table(n_objects=40, n_categorical=2, n_continuous=2, random_state=1)
    by_index = KGHA(categorical=[0, 1], n_components=2).fit(data.table)
    frame = pd.DataFrame(data.table, columns=["a", "b", "c", "d"])
    by_name = KGHA(categorical=["a", "b"], n_components=2).fit(frame)
    assert list(by_index.categorical_) == list(by_name.categorical_) == [True, True, False, False]
    with pytest.raises(ValueError, match="not in the table"):
        KGHA(categorical=["zz"]).fit(frame)


def test_estimator_contract_and_determinism():
    data = make_latent_class_table(n_objects=60, random_state=2)
    model = KGHA(random_state=3)
    with pytest.raises(NotFittedError):
        model.complete()
    assert model.fit(data.table) is model
    first = model.complete()
    second = KGHA(random_state=3).fit(data.table).complete()
    assert (first[0] == second[0]).all()
    np.testing.assert_array_equal(first[1], second[1])
    assert model.get_params()["random_state"] == 3


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (np.array([[1.0, 2.0]], dtype=object), "at least two rows"),
        (np.array([[None, None], [None, None]], dtype=object), "no observed cell"),
        (np.array([1, 2, 3], dtype=object), "2-D"),
    ],
)
def test_bad_tables_raise_value_error(table, message):
    with pytest.raises(ValueError, match=message):
        KGHA().fit(table)


def test_a_continuous_column_with_text_is_rejected():
    table = np.array([["a", 1.0], ["b", 2.0], ["a", "x"]], dtype=object)
    with pytest.raises(ValueError, match="continuous but holds 'x'"):
        KGHA(categorical=[0]).fit(table)
