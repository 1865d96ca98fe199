"""RelationalFactorization: ALS against dense reference solutions, planted matrices, unseen entities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from roar.learners import als
from roar.learners.baselines import MarginalFrequency
from roar.learners.datasets import make_stacking_matrix
from roar.learners.factorization import RelationalFactorization


def block_matrix(n=60, classes=4, latent=5, fraction=0.3, seed=0):
    """Noiseless rule[class[i], class[j]] matrix; returns (observed cells, labels, held-out cells, labels)."""
    rng = np.random.default_rng(seed)
    latent_class = rng.integers(0, latent, n)
    rule = rng.integers(0, classes, (latent, latent))
    cells = np.array([(f"o{i}", f"o{j}") for i in range(n) for j in range(n)], dtype=object)
    labels = np.array([f"e{v}" for v in rule[latent_class][:, latent_class].ravel()])
    order = rng.permutation(len(cells))
    cut = int(fraction * len(cells))
    return cells[order[:cut]], labels[order[:cut]], cells[order[cut:]], labels[order[cut:]]


def small_problem(seed=0, n_rows=7, n_cols=6, k=3, d=2, n_obs=25):
    rng = np.random.default_rng(seed)
    flat = rng.choice(n_rows * n_cols, n_obs, replace=False)
    r, c = (flat // n_cols).astype(np.int64), (flat % n_cols).astype(np.int64)
    targets = np.eye(k)[rng.integers(0, k, n_obs)] - 1.0 / k
    U, V = rng.normal(size=(n_rows, d)), rng.normal(size=(n_cols, k, d))
    A, B = rng.normal(size=(n_rows, k)), rng.normal(size=(n_cols, k))
    return r, c, targets, U, A, V, B


def test_row_and_column_steps_are_the_dense_ridge_solutions():
    r, c, targets, U, A, V, B = small_problem()
    n_rows, k, d = len(U), A.shape[1], U.shape[1]
    lam, lam_b = 0.7, 0.3
    zeros = [np.zeros_like(p) for p in (U, A, V, B)]
    order, ptr = als.csr_order(r, n_rows)
    U2, A2 = U.copy(), A.copy()
    als.row_step(ptr, c[order], targets[order], V, B, U2, A2, zeros[0], zeros[1], lam, lam_b, np.arange(n_rows))
    for i in range(n_rows):
        # the explicit design: one row [V_jt, e_t] per observed cell and category
        design, target = [], []
        for p in np.flatnonzero(r == i):
            for t in range(k):
                design.append(np.concatenate([V[c[p], t], np.eye(k)[t]]))
                target.append(targets[p, t] - B[c[p], t])
        D = np.array(design).reshape(-1, d + k)
        penalty = np.diag([lam] * d + [lam_b] * k)
        expected = np.linalg.solve(D.T @ D + penalty, D.T @ np.array(target).reshape(-1))
        np.testing.assert_allclose(np.concatenate([U2[i], A2[i]]), expected, atol=1e-10)
    order, ptr = als.csr_order(c, len(V))
    V2, B2 = V.copy(), B.copy()
    als.col_step(ptr, r[order], targets[order], U, A, V2, B2, zeros[2], zeros[3], lam, lam_b, np.arange(len(V)))
    for j in range(len(V)):
        cells = np.flatnonzero(c == j)
        D = np.column_stack([U[r[cells]], np.ones(len(cells))])
        penalty = np.diag([lam] * d + [lam_b])
        for t in range(k):
            expected = np.linalg.solve(D.T @ D + penalty, D.T @ (targets[cells, t] - A[r[cells], t]))
            np.testing.assert_allclose(np.concatenate([V2[j, t], [B2[j, t]]]), expected, atol=1e-10)


def test_als_decreases_the_objective_to_a_stationary_point_of_the_dense_problem():
    cells, labels, _, _ = block_matrix(n=20, fraction=0.4, seed=1)
    model = RelationalFactorization(rank=3, ridge=0.5, calibrate=False, max_sweeps=400, tol=1e-12, random_state=0)
    model.fit(cells, labels)
    path = np.array(model.objective_path_)
    assert np.all(np.diff(path) <= 1e-9 * path[:-1])  # block coordinate descent never goes up
    # a general-purpose solver started at the ALS solution finds nothing (noticeably) lower
    r, c = model.row_space_.lookup(cells[:, 0]), model.col_space_.lookup(cells[:, 1])
    z = np.searchsorted(model.classes_, labels)
    targets = np.eye(len(model.classes_))[z] - model.class_prior_
    shapes = [p.shape for p in model._params]
    sizes = [int(np.prod(s)) for s in shapes]
    zeros = tuple(np.zeros(s) for s in shapes)

    def unpack(theta):
        parts = np.split(theta, np.cumsum(sizes)[:-1])
        return [p.reshape(s) for p, s in zip(parts, shapes, strict=True)]

    def loss(theta):
        return als.objective(r, c, targets, *unpack(theta), zeros, 0.5, 0.5)

    theta = np.concatenate([p.ravel() for p in model._params])
    refined = minimize(loss, theta, method="L-BFGS-B", options={"maxiter": 2000})
    assert loss(theta) == pytest.approx(path[-1])
    assert refined.fun >= loss(theta) * (1 - 1e-4)


def test_noiseless_block_matrix_is_recovered_and_beats_the_marginals():
    cells, labels, test, truth = block_matrix(n=60, fraction=0.3, seed=2)
    model = RelationalFactorization(random_state=0).fit(cells, labels)
    accuracy = (model.predict(test) == truth).mean()
    baseline = (MarginalFrequency().fit(cells, labels).predict(test) == truth).mean()
    assert accuracy >= 0.97
    assert accuracy > baseline + 0.2


def test_unseen_entities_get_the_prior_and_a_lower_confidence():
    cells, labels, test, _ = block_matrix(n=40, fraction=0.3, seed=3)
    model = RelationalFactorization(random_state=0).fit(cells, labels)
    proba = model.predict_proba([("stranger", "nobody")])
    np.testing.assert_allclose(proba, model.predict_proba([("stranger", "nobody")]))
    # both unseen: the category frequencies, through the same softmax
    expected = np.exp(model.class_prior_ / model.temperature_)
    np.testing.assert_allclose(proba[0], expected / expected.sum())
    half_unseen = model.confidence(np.array([("stranger", b) for _, b in test[:50]], dtype=object))
    seen = model.confidence(test[:50])
    assert half_unseen.mean() < seen.mean()


def test_side_features_predict_an_object_with_no_observation():
    data = make_stacking_matrix(50, noise=0.0, random_state=4)
    pairs, labels = data.pairs(), data.effect.ravel()
    features = {i: data.basic_features[i] for i in range(50)}
    cold = {0, 1, 2, 3, 4}
    involves = np.array([a in cold or b in cold for a, b in pairs])
    train = np.flatnonzero(~involves & (np.random.default_rng(0).random(len(pairs)) < 0.3))
    test = np.flatnonzero(involves)
    with_f = RelationalFactorization(random_state=0).fit(pairs[train], labels[train], features, features)
    without = RelationalFactorization(random_state=0).fit(pairs[train], labels[train])
    acc_f = (with_f.predict(pairs[test]) == labels[test]).mean()
    acc = (without.predict(pairs[test]) == labels[test]).mean()
    assert acc_f > acc + 0.1


def test_warm_start_reuses_the_factors():
    cells, labels, test, truth = block_matrix(n=50, fraction=0.3, seed=5)
    settings = {"ridge": 0.3, "calibrate": False, "tol": 1e-6, "random_state": 0}
    warm = RelationalFactorization(warm_start=True, **settings).fit(cells[:-20], labels[:-20])
    converged = warm.objective_path_[-1]
    # the same cells again: it goes on from where it stopped, never above it
    warm.fit(cells[:-20], labels[:-20])
    assert warm.objective_path_[0] <= converged * (1 + 1e-12)
    warm.fit(cells, labels)
    cold = RelationalFactorization(**settings).fit(cells, labels)
    assert warm.objective_path_[0] <= cold.objective_path_[0]
    assert warm.n_sweeps_ < cold.n_sweeps_
    assert (warm.predict(test) == truth).mean() >= 0.95


def test_estimator_contract_and_bad_input():
    cells, labels, test, _ = block_matrix(n=20, fraction=0.5, seed=6)
    model = RelationalFactorization(rank=4, random_state=0)
    assert model.get_params()["rank"] == 4 and not hasattr(model, "classes_")
    assert model.fit(cells, labels) is model
    proba = model.predict_proba(test)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(model.classes_[proba.argmax(axis=1)], model.predict(test))
    np.testing.assert_allclose(model.confidence(test), proba.max(axis=1))
    assert model.row_factors_.shape == (20, 4) and model.col_factors_.shape == (20, len(model.classes_), 4)
    with pytest.raises(ValueError, match="rank"):
        RelationalFactorization(rank=0).fit(cells, labels)
    with pytest.raises(ValueError, match="ridge"):
        RelationalFactorization(ridge=-1.0).fit(cells, labels)
    with pytest.raises(ValueError, match="labels"):
        RelationalFactorization().fit(cells, labels[:-1])
    assert set(model.suggest(3)) <= set(model.untried_pairs())


def binary_block(n_rows=300, n_cols=40, fraction=0.2, seed=0):
    """A planted two-category matrix: rows and columns in 4 latent classes, the rule decides true/false."""
    rng = np.random.default_rng(seed)
    lr, lc, rule = rng.integers(0, 4, n_rows), rng.integers(0, 4, n_cols), rng.random((4, 4)) < 0.5
    cells = [(f"r{i}", f"c{j}") for i in range(n_rows) for j in range(n_cols)]
    truth = np.array([rule[lr[i], lc[j]] for i in range(n_rows) for j in range(n_cols)])
    seen = rng.random(len(cells)) < fraction
    return np.array(cells, dtype=object), truth, seen


def test_binary_scores_are_the_models_own_probabilities():
    X, y, seen = binary_block()
    model = RelationalFactorization(ridge=1.0, random_state=0).fit(X[seen], y[seen])
    s = model.binary_scores()
    r, c = model.row_space_.lookup(X[:, 0]), model.col_space_.lookup(X[:, 1])
    score = s.offset + s.row_bias[r] + s.col_bias[c] + np.einsum("nd,nd->n", s.row_factors[r], s.col_factors[c])
    assert s.cols == list(model.col_space_.names) and len(s.rows) == len(model.row_space_.names)
    np.testing.assert_allclose(1 / (1 + np.exp(-score / s.temperature)), model.predict_proba(X)[:, 1], atol=1e-12)
    with pytest.raises(ValueError, match="two categories"):
        three = RelationalFactorization(ridge=1.0).fit([("a", "x"), ("b", "x"), ("c", "y")], ["p", "q", "s"])
        three.binary_scores()


def test_refit_touched_solves_only_the_rows_and_columns_the_new_cells_touch():
    X, y, seen = binary_block(seed=1)
    model = RelationalFactorization(ridge=1.0, random_state=0).fit(X[seen], y[seen])
    before_rows, before_cols = model.row_factors_.copy(), model.col_factors_.copy()
    rng = np.random.default_rng(2)
    new = rng.choice(np.flatnonzero(~seen), 30, replace=False)
    grown = seen.copy()
    grown[new] = True
    model.refit_touched(X[grown], y[grown])
    touched_rows, touched_cols = model.touched_
    assert set(touched_rows) == set(X[new, 0]) and set(touched_cols) == set(X[new, 1])
    index = model.row_space_.index
    untouched = [index[name] for name in model.row_space_.names if name not in set(touched_rows)]
    np.testing.assert_array_equal(model.row_factors_[untouched], before_rows[untouched])
    assert not np.allclose(
        model.row_factors_[[index[n] for n in touched_rows]], before_rows[[index[n] for n in touched_rows]]
    )
    cols = model.col_space_.index
    still = [cols[name] for name in model.col_space_.names if name not in set(touched_cols)]
    np.testing.assert_array_equal(model.col_factors_[still], before_cols[still])
    # as good as refitting everything on the same cells
    full = RelationalFactorization(ridge=1.0, random_state=0).fit(X[grown], y[grown])
    held = ~grown
    touched_accuracy = (model.predict(X[held]) == y[held]).mean()
    assert touched_accuracy >= (full.predict(X[held]) == y[held]).mean() - 0.02


def test_refit_touched_handles_new_and_removed_entities_and_no_change():
    X, y, seen = binary_block(seed=3)
    model = RelationalFactorization(ridge=1.0, random_state=0).fit(X[seen], y[seen])
    model.refit_touched(X[seen], y[seen])
    assert model.touched_ == ([], []) and model.removed_ == ([], [])
    keep = seen & (X[:, 0] != "r0")  # r0 loses all of its cells
    newcomer = np.array([("fresh", "c1"), ("fresh", "c2")], dtype=object)
    model.refit_touched(np.vstack([X[keep], newcomer]), np.concatenate([y[keep], [True, False]]))
    assert model.removed_ == (["r0"], [])
    assert "fresh" in model.touched_[0] and "r0" not in model.row_space_.index
    assert model.predict_proba(newcomer).shape == (2, 2)
