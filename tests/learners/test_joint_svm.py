"""JointSVM: both losses against reference solutions, unknown labels, the decoding rule, the estimator contract."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import minimize
from sklearn.base import clone
from sklearn.datasets import make_classification, make_multilabel_classification
from sklearn.exceptions import NotFittedError
from sklearn.linear_model import Ridge
from sklearn.metrics import f1_score
from sklearn.multiclass import OneVsRestClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils.estimator_checks import check_param_validation, parametrize_with_checks

from roar.learners import JointSVM
from roar.learners.joint_svm import _best_shared_threshold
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


def test_hinge_copies_of_one_label_equal_a_bias_free_binary_svm():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    y01 = (X[:, 0] + 0.5 * X[:, 1] + 0.3 * rng.normal(size=40) > 0).astype(float)
    Y = np.repeat(y01[:, None], 5, axis=1)
    model = JointSVM(
        loss="hinge",
        C=1.0,
        kernel="rbf",
        gamma=0.5,
        center_outputs=False,
        bias=0.0,
        decoding="per_label",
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


def ridge_reference(X: np.ndarray, Y: np.ndarray, C: float, X_new: np.ndarray) -> np.ndarray:
    """Per-label ridge with an intercept on ±1 codes, features scaled to unit mean squared norm after centring."""
    scale = np.sqrt(((X - X.mean(axis=0)) ** 2).sum(axis=1).mean())
    out = np.empty((len(X_new), Y.shape[1]))
    for t in range(Y.shape[1]):
        known = ~np.isnan(Y[:, t])
        model = Ridge(alpha=1.0 / C).fit(X[known] / scale, 2 * Y[known, t] - 1)
        out[:, t] = model.predict(X_new / scale)
    return out


@pytest.mark.parametrize("n_features", [5, 80])  # fewer features than samples (primal form) and more (dual)
def test_squared_loss_is_one_ridge_per_label_from_one_shared_system(n_features):
    X, Y = make_multilabel_classification(n_samples=60, n_features=n_features, n_classes=4, random_state=0)
    X = X.astype(float)
    model = JointSVM(kernel="linear", C=0.3).fit(X[:50], Y[:50])
    np.testing.assert_allclose(model.decision_function(X[50:]), ridge_reference(X[:50], Y[:50], 0.3, X[50:]), atol=1e-8)


def test_unknown_labels_are_left_out_of_the_squared_loss():
    X, Y = make_multilabel_classification(n_samples=90, n_features=6, n_classes=4, random_state=1)
    Y = Y.astype(float)
    holes = Y.copy()
    holes[::3, 1] = np.nan
    holes[1::4, 3] = np.nan
    model = JointSVM(kernel="linear", C=1.0).fit(X, holes)
    # the least-squares fit on the known entries alone, label by label
    np.testing.assert_allclose(model.decision_function(X), ridge_reference(X, holes, 1.0, X), atol=1e-3)
    # and a NaN is not a 0: treating the holes as negatives changes the fit
    as_zero = JointSVM(kernel="linear", C=1.0).fit(X, np.nan_to_num(holes))
    assert np.abs(as_zero.decision_function(X) - model.decision_function(X))[:, [1, 3]].max() > 0.05


def test_hinge_unknown_labels_constrain_nothing():
    X, Y = make_multilabel_classification(n_samples=80, n_features=6, n_classes=4, random_state=1)
    Y = Y.astype(float)
    params = dict(loss="hinge", decoding="per_label", tol=1e-9, random_state=0)
    holes = Y.copy()
    holes[::3, 1] = np.nan
    holes[1::4, 3] = np.nan
    with_nan = JointSVM(**params).fit(X, holes)
    codes, _ = with_nan._codes(holes)
    assert np.all(codes[np.isnan(holes)] == 0.0)
    as_zero = JointSVM(**params).fit(X, np.nan_to_num(holes))
    assert not np.allclose(with_nan.alpha_, as_zero.alpha_, atol=1e-4)


def test_hinge_unknown_label_rows_drop_out_of_the_output_kernel():
    _, Y = make_multilabel_classification(n_samples=60, n_features=5, n_classes=3, random_state=2)
    Y = Y.astype(float)
    model = JointSVM(loss="hinge", center_outputs=False, random_state=0)
    Y_holes = Y.copy()
    Y_holes[:, 2] = np.nan
    kept = model._codes(Y[:, :2])[0]
    model.output_matrix_ = np.eye(3)
    with_holes = model._output_kernel(model._codes(Y_holes)[0], model._codes(Y_holes)[0]) * 3
    model.output_matrix_ = np.eye(2)
    removed = model._output_kernel(kept, kept) * 2
    np.testing.assert_allclose(with_holes, removed)


# ---------------------------------------------------------------- the decoding rule
def test_shared_threshold_on_a_case_with_a_known_answer():
    scores = np.array([[0.9, 0.1], [0.8, 0.7], [0.3, 0.2], [0.05, 0.0]])
    truth = np.array([[1, 0], [1, 1], [0, 0], [1, 0]], dtype=bool)
    # sorted: 0.9+ 0.8+ 0.7+ 0.3 0.2 0.1 0.05+ 0.0; the cut between 0.7 and 0.3 gives tp 3, 3 predicted, 4 positives
    threshold, f1 = _best_shared_threshold(scores, truth)
    assert threshold == pytest.approx(0.5) and f1 == pytest.approx(6 / 7)
    # giving every empty row its best label: at the same cut the last two rows get 0.3 (wrong) and 0.05 (right)
    threshold, f1 = _best_shared_threshold(scores, truth, at_least_one=True)
    assert threshold == pytest.approx(0.5) and f1 == pytest.approx(8 / 9)


@pytest.mark.parametrize("seed", range(3))
def test_shared_threshold_is_the_best_of_every_cut(seed):
    """Against brute force, with ties, unknown entries and few positives among many (the partial sort)."""
    rng = np.random.default_rng(seed)
    Y = (rng.random((300, 20)) < 0.02).astype(float)
    Y[rng.random(Y.shape) < 0.1] = np.nan
    scores = np.round(rng.normal(size=Y.shape) + 2.0 * np.nan_to_num(Y), 1)
    known = ~np.isnan(Y)
    for at_least_one in (False, True):
        threshold, f1 = _best_shared_threshold(scores, Y == 1, known, at_least_one=at_least_one)

        def f1_at(cut: float, at_least_one: bool = at_least_one) -> float:
            predicted = scores > cut
            if at_least_one:
                empty = np.flatnonzero(~predicted.any(axis=1))
                predicted[empty, scores[empty].argmax(axis=1)] = True
            tp = (predicted & (Y == 1)).sum()
            return 2 * tp / ((predicted & known).sum() + (Y == 1).sum())

        cuts = np.concatenate([np.unique(scores) - 0.05, [scores.max() + 1]])
        assert f1 == pytest.approx(max(f1_at(c) for c in cuts)) == pytest.approx(f1_at(threshold))


def test_predict_gives_an_empty_row_its_best_label_when_the_rule_is_on():
    X, Y = make_multilabel_classification(n_samples=200, n_features=8, n_classes=6, random_state=7)
    model = JointSVM(random_state=0).fit(X[:150], Y[:150])
    model.at_least_one_ = True
    model.thresholds_ = np.full(6, 1e9)  # nothing passes: every row falls back to its best label
    predicted = model.predict(X[150:])
    assert np.all(predicted.sum(axis=1) == 1)
    np.testing.assert_array_equal(predicted.argmax(axis=1), model.decision_function(X[150:]).argmax(axis=1))


# ---------------------------------------------------------------- accuracy
@pytest.fixture(scope="module")
def small_problem():
    X, Y = make_multilabel_classification(n_samples=400, n_features=10, n_classes=5, random_state=3)
    X = StandardScaler().fit_transform(X)
    return X[:300], Y[:300], X[300:], Y[300:]


CONFIGURATIONS = [
    dict(),
    dict(kernel="linear"),
    dict(kernel="rbf", decoding="per_label"),
    *[
        dict(loss="hinge", output_kernel=out, decoding=dec, cv=cv)
        for out in ("linear", "odds_ratio", "polynomial")
        for dec in ("per_label", "transfer")
        for cv in (None, 3)
    ],
]


@pytest.mark.parametrize("params", CONFIGURATIONS, ids=lambda p: ",".join(f"{k}={v}" for k, v in p.items()))
def test_every_configuration_beats_predicting_every_label(small_problem, params):
    X, Y, X_test, Y_test = small_problem
    model = JointSVM(random_state=0, **params).fit(X, Y)
    predicted = model.predict(X_test)
    assert predicted.shape == (100, 5) and set(np.unique(predicted)) <= {0, 1}
    every_label = f1_score(Y_test, np.ones_like(Y_test), average="micro")
    assert f1_score(Y_test, predicted, average="micro") > every_label + 0.03
    proba = model.predict_proba(X_test)
    assert proba.shape == (100, 5) and np.all((proba >= 0) & (proba <= 1))


def test_default_is_at_least_as_good_as_one_vs_rest_svc(small_problem):
    X, Y, X_test, Y_test = small_problem
    joint = f1_score(Y_test, JointSVM(random_state=0).fit(X, Y).predict(X_test), average="micro")
    ovr = f1_score(Y_test, OneVsRestClassifier(SVC()).fit(X, Y).predict(X_test), average="micro")
    assert joint >= ovr


def test_probabilities_are_calibrated_on_held_out_scores(small_problem):
    X, Y, X_test, Y_test = small_problem
    proba = JointSVM(random_state=0).fit(X, Y).predict_proba(X_test)
    # Brier score well under that of the label frequencies alone
    prior = np.broadcast_to(Y.mean(axis=0), Y_test.shape)
    assert ((proba - Y_test) ** 2).mean() < 0.8 * ((prior - Y_test) ** 2).mean()


# ---------------------------------------------------------------- inputs
@pytest.mark.parametrize("loss", ["squared", "hinge"])
def test_precomputed_kernel_gives_the_same_model(loss):
    X, Y = make_multilabel_classification(n_samples=120, n_features=6, n_classes=3, random_state=4)
    dense = JointSVM(loss=loss, kernel="rbf", gamma=0.2, C=1.0, random_state=0).fit(X[:90], Y[:90])
    K = kernel_matrix(X[:90], kind="rbf", gamma=0.2)
    pre = JointSVM(loss=loss, kernel="precomputed", C=1.0, random_state=0).fit(K, Y[:90])
    K_test = kernel_matrix(X[90:], X[:90], kind="rbf", gamma=0.2)
    np.testing.assert_allclose(pre.decision_function(K_test), dense.decision_function(X[90:]), atol=1e-8)


def test_sparse_input_is_the_same_model_with_a_linear_kernel():
    X, Y = make_multilabel_classification(n_samples=150, n_features=30, n_classes=4, random_state=5)
    X[X < 2] = 0  # mostly zeros, like bag-of-words
    dense = JointSVM(kernel="linear", random_state=0).fit(X[:100], Y[:100])
    sparse = JointSVM(random_state=0).fit(sp.csr_matrix(X[:100]), Y[:100])
    assert sparse.kernel_ == "linear" and sparse.C_ == dense.C_
    np.testing.assert_allclose(sparse.decision_function(sp.csr_matrix(X[100:])), dense.decision_function(X[100:]))


def test_large_rbf_problems_use_landmarks(monkeypatch):
    import roar.learners.joint_svm as joint_svm

    monkeypatch.setattr(joint_svm, "MAX_EXACT", 100)
    monkeypatch.setattr(joint_svm, "LANDMARKS", 80)
    X, Y = make_multilabel_classification(n_samples=200, n_features=5, n_classes=3, random_state=6)
    model = JointSVM(kernel="rbf", gamma=0.01, C=1.0, random_state=0).fit(X[:150], Y[:150])
    assert model.landmarks_.shape == (80, 5)
    exact = JointSVM(kernel="rbf", gamma=0.01, C=1.0)
    monkeypatch.setattr(joint_svm, "MAX_EXACT", 2000)
    exact.fit(X[:150], Y[:150])
    assert np.corrcoef(model.decision_function(X[150:]).ravel(), exact.decision_function(X[150:]).ravel())[0, 1] > 0.99


# ---------------------------------------------------------------- estimator contract
@parametrize_with_checks([JointSVM(random_state=0), JointSVM(loss="hinge", random_state=0)])
def test_scikit_learn_checks(estimator, check):
    """Every generic check, strict: none is expected to fail."""
    check(estimator)


def test_every_parameter_is_validated_by_its_constraint():
    check_param_validation("JointSVM", JointSVM(random_state=0))


@pytest.mark.parametrize("loss", ["squared", "hinge"])
def test_a_1d_y_is_one_class_per_sample(loss):
    X, y = make_classification(n_samples=150, n_features=6, n_informative=4, n_classes=3, random_state=0)
    names = np.array(["ball", "cup", "box"])[y]
    model = JointSVM(loss=loss, random_state=0).fit(X[:100], names[:100])
    assert list(model.classes_) == ["ball", "box", "cup"] and model.n_labels_ == 3
    predicted = model.predict(X[100:])
    assert predicted.shape == (50,) and set(predicted) <= set(names)
    assert (predicted == names[100:]).mean() > 0.6  # three classes: chance is 1/3
    np.testing.assert_allclose(model.predict_proba(X[100:]).sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="not NaN"):
        JointSVM(loss=loss).fit(X[:10], np.array([0.0, 1.0, np.nan, 1, 0, 0, 1, 1, 0, 1]))


def test_multilabel_contract():
    X, Y = make_multilabel_classification(n_samples=80, n_features=4, n_classes=3, random_state=5)
    model = JointSVM(C=2.0, random_state=1)
    params = model.get_params()
    assert clone(model).get_params() == params
    with pytest.raises(NotFittedError):
        model.predict(X)
    assert model.fit(X, Y) is model
    assert model.get_params() == params  # fit changes no parameter
    assert model.n_features_in_ == 4 and model.n_labels_ == 3
    again = clone(model).fit(X.astype(np.float32), Y)
    np.testing.assert_allclose(again.predict_proba(X), model.predict_proba(X), atol=1e-6)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(model)).predict(X), model.predict(X))
    # rows are predicted independently of each other and of their order
    order = np.random.default_rng(0).permutation(len(X))
    np.testing.assert_allclose(model.decision_function(X[order]), model.decision_function(X)[order], atol=1e-10)
    np.testing.assert_allclose(model.decision_function(X[:7]), model.decision_function(X)[:7], atol=1e-10)
    np.testing.assert_allclose(model.decision_function(np.asfortranarray(X)), model.decision_function(X))
    one_feature = JointSVM(random_state=0).fit(X[:, :1], Y)
    assert one_feature.predict(X[:, :1]).shape == Y.shape
    with pytest.raises(ValueError, match="X has 3 features, but JointSVM is expecting 4 features"):
        model.predict(X[:, :3])


@pytest.mark.parametrize(
    ("X", "Y", "message"),
    [
        (np.zeros((0, 2)), np.zeros((0, 1)), "minimum of 1 is required"),
        (np.ones((3, 2)), np.ones((2, 1)), "n = 3 rows"),
        (np.ones((3, 2)), np.array([[0], [1], [2]]), "0, 1 or NaN"),
        (np.array([[1.0, np.nan], [0, 1], [1, 1]]), np.ones((3, 1)), "NaN"),
        (np.ones(3), np.ones((3, 1)), "2D"),
        (np.ones((3, 2)), None, "requires y"),
    ],
)
def test_bad_input_raises_value_error(X, Y, message):
    with pytest.raises(ValueError, match=message):
        JointSVM().fit(X, Y)


def test_bad_parameters_raise_value_error():
    X, Y = make_multilabel_classification(n_samples=20, n_features=3, n_classes=2, random_state=6)
    bad = (
        dict(C=0),
        dict(kernel="magic"),
        dict(loss="x"),
        dict(gamma=-1.0),
        dict(output_kernel="odds_ratio"),  # the squared loss has the linear output kernel only
        dict(decoding="transfer"),
        dict(loss="hinge", decoding="shared"),
        dict(loss="hinge", bias=-1),
    )
    for params in bad:
        with pytest.raises(ValueError):
            JointSVM(**params).fit(X, Y)
