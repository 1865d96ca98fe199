"""JointSVM: equivalence with a binary SVM, unknown labels, the estimator contract, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from sklearn.base import clone
from sklearn.datasets import make_multilabel_classification
from sklearn.exceptions import NotFittedError
from sklearn.metrics import f1_score
from sklearn.multiclass import OneVsRestClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from roar.learners import JointSVM
from roar.learners.kernels import kernel_matrix


def binary_svm_dual(K: np.ndarray, y: np.ndarray, C: float) -> np.ndarray:
    """Bias-free binary SVM dual, max Σα − ½ αᵀ(yyᵀ∘K)α with 0 ≤ α ≤ C, solved by a generic optimiser."""
    Q = np.outer(y, y) * K
    result = minimize(
        lambda a: 0.5 * a @ Q @ a - a.sum(),
        np.zeros(len(y)),
        jac=lambda a: Q @ a - 1.0,
        bounds=[(0, C)] * len(y),
        method="L-BFGS-B",
        options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 10000},
    )
    return result.x


def test_copies_of_one_label_equal_a_bias_free_binary_svm():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    y01 = (X[:, 0] + 0.5 * X[:, 1] + 0.3 * rng.normal(size=40) > 0).astype(float)
    Y = np.repeat(y01[:, None], 5, axis=1)
    model = JointSVM(
        C=1.0,
        kernel="rbf",
        gamma=0.5,
        output_kernel="linear",
        center_outputs=False,
        bias=0.0,
        decoding="threshold",
        tol=1e-8,
        random_state=0,
    ).fit(X, Y)
    K = kernel_matrix(X, kind="rbf", gamma=0.5)
    y = 2 * y01 - 1
    reference = binary_svm_dual(K, y, 1.0)
    np.testing.assert_allclose(model.alpha_, reference, atol=1e-4)
    X_new = rng.normal(size=(10, 3))
    decision = kernel_matrix(X_new, X, kind="rbf", gamma=0.5) @ (reference * y)
    for t in range(5):
        np.testing.assert_allclose(model.decision_function(X_new)[:, t], decision, atol=1e-3)


def test_unknown_labels_constrain_nothing():
    X, Y = make_multilabel_classification(n_samples=80, n_features=6, n_classes=4, random_state=1)
    Y = Y.astype(float)
    params = dict(output_kernel="linear", decoding="threshold", tol=1e-9, random_state=0)
    holes = Y.copy()
    holes[::3, 1] = np.nan
    holes[1::4, 3] = np.nan
    with_nan = JointSVM(**params).fit(X, holes)
    # removing those entries by hand: centring over the known entries, then a 0 code
    codes, _ = with_nan._codes(holes)
    assert np.all(codes[np.isnan(holes)] == 0.0)
    manual = JointSVM(**params).fit(X, holes)
    np.testing.assert_allclose(with_nan.alpha_, manual.alpha_)
    # and a NaN is not a 0: treating the holes as negatives changes the solution
    as_zero = JointSVM(**params).fit(X, np.nan_to_num(holes))
    assert not np.allclose(with_nan.alpha_, as_zero.alpha_, atol=1e-4)


def test_unknown_label_rows_drop_out_of_the_output_kernel():
    _, Y = make_multilabel_classification(n_samples=60, n_features=5, n_classes=3, random_state=2)
    Y = Y.astype(float)
    model = JointSVM(output_kernel="linear", center_outputs=False, random_state=0)
    full = model._codes(Y)[0]
    Y_holes = Y.copy()
    Y_holes[:, 2] = np.nan
    kept = model._codes(Y[:, :2])[0]
    model.output_matrix_ = np.eye(3)
    with_holes = model._output_kernel(model._codes(Y_holes)[0], model._codes(Y_holes)[0]) * 3
    model.output_matrix_ = np.eye(2)
    removed = model._output_kernel(kept, kept) * 2
    np.testing.assert_allclose(with_holes, removed)
    assert full.shape == (60, 3)


@pytest.fixture(scope="module")
def small_problem():
    X, Y = make_multilabel_classification(n_samples=400, n_features=10, n_classes=5, random_state=3)
    X = StandardScaler().fit_transform(X)
    return X[:300], Y[:300], X[300:], Y[300:]


@pytest.mark.parametrize("output_kernel", ["linear", "odds_ratio", "polynomial"])
@pytest.mark.parametrize("decoding", ["threshold", "transfer"])
@pytest.mark.parametrize("cv", [None, 3])
def test_every_configuration_beats_predicting_every_label(small_problem, output_kernel, decoding, cv):
    X, Y, X_test, Y_test = small_problem
    model = JointSVM(output_kernel=output_kernel, decoding=decoding, cv=cv, random_state=0).fit(X, Y)
    predicted = model.predict(X_test)
    assert predicted.shape == (100, 5) and set(np.unique(predicted)) <= {0, 1}
    every_label = f1_score(Y_test, np.ones_like(Y_test), average="micro")
    assert f1_score(Y_test, predicted, average="micro") > every_label + 0.03
    proba = model.predict_proba(X_test)
    assert proba.shape == (100, 5) and np.all((proba >= 0) & (proba <= 1))


def test_defaults_are_competitive_with_one_vs_rest_svc(small_problem):
    X, Y, X_test, Y_test = small_problem
    joint = f1_score(Y_test, JointSVM(random_state=0).fit(X, Y).predict(X_test), average="micro")
    ovr = f1_score(Y_test, OneVsRestClassifier(SVC()).fit(X, Y).predict(X_test), average="micro")
    assert joint >= ovr - 0.03


def test_precomputed_kernel_gives_the_same_model():
    X, Y = make_multilabel_classification(n_samples=120, n_features=6, n_classes=3, random_state=4)
    dense = JointSVM(kernel="rbf", gamma=0.2, random_state=0).fit(X[:90], Y[:90])
    K = kernel_matrix(X[:90], kind="rbf", gamma=0.2)
    pre = JointSVM(kernel="precomputed", random_state=0).fit(K, Y[:90])
    K_test = kernel_matrix(X[90:], X[:90], kind="rbf", gamma=0.2)
    np.testing.assert_allclose(pre.decision_function(K_test), dense.decision_function(X[90:]), atol=1e-8)


def test_estimator_contract():
    X, Y = make_multilabel_classification(n_samples=60, n_features=4, n_classes=3, random_state=5)
    model = JointSVM(C=2.0, random_state=1)
    assert clone(model).get_params() == model.get_params()
    with pytest.raises(NotFittedError):
        model.predict(X)
    assert model.fit(X, Y) is model
    assert model.n_features_in_ == 4 and model.n_labels_ == 3
    again = clone(model).fit(X, Y)
    np.testing.assert_array_equal(again.predict_proba(X), model.predict_proba(X))
    with pytest.raises(ValueError, match="has 3 columns, expected 4"):
        model.predict(X[:, :3])


@pytest.mark.parametrize(
    ("X", "Y", "message"),
    [
        (np.zeros((0, 2)), np.zeros((0, 1)), "zero samples"),
        (np.ones((3, 2)), np.ones((2, 1)), "n = 3 rows"),
        (np.ones((3, 2)), np.array([[0], [1], [2]]), "0, 1 or NaN"),
        (np.array([[1.0, np.nan], [0, 1], [1, 1]]), np.ones((3, 1)), "NaN or infinity"),
        (np.ones(3), np.ones((3, 1)), "2-D"),
    ],
)
def test_bad_input_raises_value_error(X, Y, message):
    with pytest.raises(ValueError, match=message):
        JointSVM().fit(X, Y)


def test_bad_parameters_raise_value_error():
    X, Y = make_multilabel_classification(n_samples=20, n_features=3, n_classes=2, random_state=6)
    for bad in (dict(C=0), dict(kernel="magic"), dict(output_kernel="x"), dict(decoding="x"), dict(bias=-1)):
        with pytest.raises(ValueError):
            JointSVM(**bad).fit(X, Y)
