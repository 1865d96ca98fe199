"""The max-margin dual solver: KKT conditions, agreement with a generic QP solver, grouped bounds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import LinearConstraint, minimize

from roar.learners.mmr import HadamardKernel, kkt_violation, solve_dual


def random_problem(n: int, seed: int, factors: int = 2):
    rng = np.random.default_rng(seed)
    mats, idx = [], []
    for _ in range(factors):
        X = rng.normal(size=(n, 3))
        mats.append(np.exp(-0.5 * ((X[:, None] - X[None]) ** 2).sum(-1)))  # PSD RBF
        idx.append(np.arange(n))
    return HadamardKernel(tuple(mats), tuple(idx)), rng.uniform(0.5, 1.5, size=n)


def scipy_solution(Q, q, C, groups=None, cap=None):
    n = len(q)
    constraints = []
    if groups is not None:
        A = np.zeros((groups.max() + 1, n))
        A[groups, np.arange(n)] = 1.0
        constraints.append(LinearConstraint(A, -np.inf, cap))
    result = minimize(
        lambda a: 0.5 * a @ Q @ a - q @ a,
        np.zeros(n),
        jac=lambda a: Q @ a - q,
        bounds=[(0, C)] * n,
        constraints=constraints,
        method="trust-constr",
        options={"gtol": 1e-10, "xtol": 1e-12, "maxiter": 5000},
    )
    return result.x, -result.fun


@pytest.mark.parametrize("seed", range(4))
def test_reaches_kkt_and_matches_a_generic_qp_solver(seed):
    kernel, q = random_problem(12, seed)
    Q = kernel.dense()
    solution = solve_dual(kernel, q=q, C=2.0, tol=1e-8, random_state=seed)
    assert solution.converged
    assert kkt_violation(Q, q, solution.alpha, 2.0) <= 1e-7
    ref_alpha, ref_objective = scipy_solution(Q, q, 2.0)
    assert solution.objective == pytest.approx(ref_objective, rel=1e-5)
    np.testing.assert_allclose(solution.alpha, ref_alpha, atol=2e-3)


@pytest.mark.parametrize("seed", range(4))
def test_grouped_bounds_are_respected_and_optimal(seed):
    kernel, q = random_problem(15, seed, factors=3)
    Q = kernel.dense()
    groups = np.arange(15) % 4
    solution = solve_dual(kernel, q=q * 3, C=1.0, groups=groups, group_caps=1.0, tol=1e-8, random_state=seed)
    sums = np.bincount(groups, weights=solution.alpha)
    assert np.all(sums <= 1.0 + 1e-9) and np.all(solution.alpha >= 0)
    assert np.any(sums > 1.0 - 1e-6)  # q is large enough that groups are tight
    assert kkt_violation(Q, q * 3, solution.alpha, 1.0, groups, 1.0) <= 1e-6
    _, ref_objective = scipy_solution(Q, q * 3, 1.0, groups, 1.0)
    assert solution.objective == pytest.approx(ref_objective, rel=1e-5)


def test_block_diagonal_problem_equals_its_dense_solution():
    rng = np.random.default_rng(3)
    blocks = np.sort(rng.integers(0, 5, size=30))
    X = rng.normal(size=(30, 2))
    K = np.exp(-((X[:, None] - X[None]) ** 2).sum(-1))
    same_block = (blocks[:, None] == blocks[None, :]).astype(float)
    kernel = HadamardKernel((K, same_block), (np.arange(30), np.arange(30)))
    # the blocked solve visits one block at a time, so the two take different paths to the same optimum
    dense = solve_dual(kernel, C=1.0, tol=1e-9, max_sweeps=20_000)
    blocked = solve_dual(kernel, C=1.0, tol=1e-9, blocks=blocks, max_sweeps=20_000)
    assert dense.converged and blocked.converged
    np.testing.assert_allclose(blocked.alpha, dense.alpha, atol=1e-6)


def test_warm_start_from_the_solution_needs_no_sweep():
    kernel, q = random_problem(40, 7)
    first = solve_dual(kernel, q=q, C=1.0, tol=1e-6)
    again = solve_dual(kernel, q=q, C=1.0, tol=1e-6, alpha0=first.alpha)
    assert again.sweeps == 0 and again.converged


def test_warm_start_is_projected_onto_the_feasible_set():
    kernel, q = random_problem(10, 1)
    groups = np.zeros(10, dtype=int)
    solution = solve_dual(kernel, q=q, C=1.0, groups=groups, group_caps=1.0, alpha0=np.full(10, 5.0), tol=1e-8)
    assert solution.alpha.sum() <= 1.0 + 1e-9 and solution.alpha.max() <= 1.0


def test_bad_arguments_raise_value_error():
    kernel, _ = random_problem(5, 0)
    with pytest.raises(ValueError, match="C must be"):
        solve_dual(kernel, C=-1.0)
    with pytest.raises(ValueError, match="sorted by block"):
        solve_dual(kernel, blocks=np.array([1, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="same length"):
        HadamardKernel((np.eye(3), np.eye(3)), (np.arange(3), np.arange(2)))


def test_offset_acts_as_a_constant_added_before_the_output_factor():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(14, 2))
    K = np.exp(-((X[:, None] - X[None]) ** 2).sum(-1))
    labels = rng.integers(0, 2, size=14)
    signs = np.array([[1.0, -1.0], [-1.0, 1.0]])
    kernel = HadamardKernel((K, signs), (np.arange(14), labels), offset=1.0)
    Q = kernel.dense()
    s = np.where(labels == 1, 1.0, -1.0)
    np.testing.assert_allclose(Q, (K + 1.0) * np.outer(s, s))
    solution = solve_dual(kernel, C=1.0, tol=1e-8)
    assert kkt_violation(Q, np.ones(14), solution.alpha, 1.0) <= 1e-7


def test_stored_rows_of_q_give_the_solution_of_the_factors(monkeypatch):
    """Q stored block by block (small problems) and Q gathered from its factors on the fly are the same Q."""
    import roar.learners.mmr as mmr

    rng = np.random.default_rng(4)
    blocks = np.sort(rng.integers(0, 6, size=60))
    X = rng.normal(size=(60, 3))
    same_block = (blocks[:, None] == blocks[None, :]).astype(float)
    kernel = HadamardKernel((np.exp(-0.5 * ((X[:, None] - X[None]) ** 2).sum(-1)), same_block), (np.arange(60),) * 2)
    q = rng.uniform(0.5, 1.5, size=60)
    groups = rng.integers(0, 5, size=60)  # shared slack across blocks, as Knowledge Propagation's columns
    stored = solve_dual(kernel, q=q, C=1.0, groups=groups, group_caps=2.0, blocks=blocks, tol=1e-8)
    monkeypatch.setattr(mmr, "MAX_STORED_ENTRIES", 0)
    gathered = solve_dual(kernel, q=q, C=1.0, groups=groups, group_caps=2.0, blocks=blocks, tol=1e-8)
    assert stored.sweeps == gathered.sweeps
    np.testing.assert_array_equal(stored.alpha, gathered.alpha)
