"""Alternating least squares over observed cells only: the numerical core of the factorisation.

The model of a relation matrix with k categories (see roar.learners.factorization):

    s(i, j, t) = U_i · V_{j,t} + A_{i,t} + B_{j,t}        (i row, j column, t category)

fitted to one-hot targets Y_{ijt} on the observed cells Ω by

    L = Σ_{(i,j)∈Ω} Σ_t (s(i,j,t) − Y_{ijt})²
        + λ Σ_i ‖U_i − P_i‖² + λ_b Σ_i ‖A_i − Pa_i‖² + λ Σ_j ‖V_j − Q_j‖² + λ_b Σ_j ‖B_j − Qb_j‖²,

with P, Pa, Q, Qb prior means (zero, or a regression on side features). Each
block is a ridge regression with a closed form:

* row step: for row i the unknowns θ_i = [U_i, A_i] (d + k numbers) see one
  design row x = [V_{j,t}, e_t] with target Y_{ijt} − B_{j,t} per observed cell
  and category, so (Σ x xᵀ + Λ) θ_i = Σ x y + Λ θ_prior — one (d+k)² system;
* column step: for column j and category t the unknowns [V_{j,t}, B_{j,t}] see
  x = [U_i, 1] with target Y_{ijt} − A_{i,t}; the Gram matrix Σ x xᵀ is the
  same for every t, so one (d+1)² factorisation solves all k.

Every step is the exact minimiser of L over its block, so L never increases
(block coordinate descent on a function bounded below). The cost of a sweep
is O(|Ω| k d² + (rows + columns)(d + k)³): linear in the observed cells, no
dense rows × columns array is ever formed, and a subset of rows or columns
can be updated alone (warm refits after a few new observations).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def row_step(indptr, cols, targets, V, B, U, A, prior_U, prior_A, lam, lam_b, which):
    """Solve the ridge system of every row in ``which``; cells of row i are indptr[i]:indptr[i+1]."""
    d = U.shape[1]
    k = A.shape[1]
    D = d + k
    for w in range(which.shape[0]):
        i = which[w]
        G = np.zeros((D, D))
        h = np.zeros(D)
        for p in range(indptr[i], indptr[i + 1]):
            j = cols[p]
            for t in range(k):
                y = targets[p, t] - B[j, t]
                for a in range(d):
                    va = V[j, t, a]
                    h[a] += va * y
                    for b in range(a, d):
                        G[a, b] += va * V[j, t, b]
                    G[a, d + t] += va
                G[d + t, d + t] += 1.0
                h[d + t] += y
        for a in range(D):
            for b in range(a):
                G[a, b] = G[b, a]
        for a in range(d):
            G[a, a] += lam
            h[a] += lam * prior_U[i, a]
        for t in range(k):
            G[d + t, d + t] += lam_b
            h[d + t] += lam_b * prior_A[i, t]
        sol = np.linalg.solve(G, h)
        U[i] = sol[:d]
        A[i] = sol[d:]


@nb.njit(cache=True, nogil=True)
def col_step(indptr, rows, targets, U, A, V, B, prior_V, prior_B, lam, lam_b, which):
    """Solve the ridge systems of every column in ``which`` (all categories share one Gram matrix)."""
    d = U.shape[1]
    k = A.shape[1]
    D = d + 1
    for w in range(which.shape[0]):
        j = which[w]
        G = np.zeros((D, D))
        H = np.zeros((D, k))
        for p in range(indptr[j], indptr[j + 1]):
            i = rows[p]
            for a in range(d):
                ua = U[i, a]
                for b in range(a, d):
                    G[a, b] += ua * U[i, b]
                G[a, d] += ua
                for t in range(k):
                    H[a, t] += ua * (targets[p, t] - A[i, t])
            G[d, d] += 1.0
            for t in range(k):
                H[d, t] += targets[p, t] - A[i, t]
        for a in range(D):
            for b in range(a):
                G[a, b] = G[b, a]
        for a in range(d):
            G[a, a] += lam
            for t in range(k):
                H[a, t] += lam * prior_V[j, t, a]
        G[d, d] += lam_b
        for t in range(k):
            H[d, t] += lam_b * prior_B[j, t]
        X = np.linalg.solve(G, H)
        for t in range(k):
            V[j, t] = X[:d, t]
            B[j, t] = X[d, t]


@nb.njit(cache=True, nogil=True)
def cell_scores(r, c, U, A, V, B):
    """s(i, j, t) for given cells; an index of −1 stands for an entity with zero factors and biases."""
    n = r.shape[0]
    d = U.shape[1]
    k = A.shape[1]
    out = np.zeros((n, k))
    for p in range(n):
        i = r[p]
        j = c[p]
        for t in range(k):
            s = 0.0
            if i >= 0:
                s += A[i, t]
            if j >= 0:
                s += B[j, t]
            if i >= 0 and j >= 0:
                for a in range(d):
                    s += U[i, a] * V[j, t, a]
            out[p, t] = s
    return out


def csr_order(index: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A stable sort of cells by ``index`` and the CSR pointer of each entity's run of cells."""
    order = np.argsort(index, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(index, minlength=n), out=indptr[1:])
    return order, indptr


def objective(r, c, targets, U, A, V, B, priors, lam: float, lam_b: float) -> float:
    """L above; ``priors`` = (P, Pa, Q, Qb)."""
    P, Pa, Q, Qb = priors
    residual = cell_scores(r, c, U, A, V, B) - targets
    return float(
        (residual**2).sum()
        + lam * (((U - P) ** 2).sum() + ((V - Q) ** 2).sum())
        + lam_b * (((A - Pa) ** 2).sum() + ((B - Qb) ** 2).sum())
    )
