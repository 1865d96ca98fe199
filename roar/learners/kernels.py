"""Kernel matrices and the two standard ways of conditioning them.

* ``normalize`` rescales to unit feature norm, K_ij / sqrt(K_ii K_jj), so that
  every entity counts equally however many observations built its features.
* ``center`` centres the features in the kernel's feature space (H K H with
  H = I − 11ᵀ/n), removing the common component shared by all entities.

Both keep a kernel positive semi-definite.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

KernelName = Literal["linear", "polynomial", "rbf", "precomputed"]


def kernel_matrix(
    X: np.ndarray,
    Y: np.ndarray | None = None,
    kind: KernelName = "linear",
    gamma: float | None = None,
    degree: int = 2,
    coef0: float = 1.0,
) -> np.ndarray:
    """K(X, Y) for the named kernel; ``precomputed`` returns X itself.

    RBF without ``gamma`` uses the median heuristic: gamma = 1 / median of the
    squared distances between distinct rows of X, which adapts to the scale of
    the features instead of assuming they are standardised.
    """
    X = np.asarray(X, dtype=np.float64)
    if kind == "precomputed":
        return X
    Y = X if Y is None else np.asarray(Y, dtype=np.float64)
    if kind == "linear":
        return X @ Y.T
    if kind == "polynomial":
        g = 1.0 / X.shape[1] if gamma is None else gamma
        return (g * (X @ Y.T) + coef0) ** degree
    if kind == "rbf":
        g = median_gamma(X) if gamma is None else gamma
        K = squared_distances(X, Y)
        K *= -g
        return np.exp(K, out=K)
    raise ValueError(f"unknown kernel '{kind}' (linear, polynomial, rbf or precomputed)")


def squared_distances(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """‖x − y‖² for all pairs through one matrix product (BLAS), clipped at 0 against rounding."""
    sq = X @ Y.T  # in place from here on: these matrices are the biggest objects a fit makes
    sq *= -2.0
    sq += (X * X).sum(axis=1)[:, None]
    sq += (Y * Y).sum(axis=1)[None, :]
    return np.maximum(sq, 0.0, out=sq)


def median_gamma(X: np.ndarray) -> float:
    """1 / median squared distance between distinct rows (1.0 when all rows coincide)."""
    X = np.asarray(X, dtype=np.float64)
    if len(X) > 2000:  # a sample is enough for a median
        X = X[np.random.default_rng(0).choice(len(X), 2000, replace=False)]
    sq = squared_distances(X, X)
    positive = sq[np.triu_indices(len(X), 1)]
    positive = positive[positive > 0]
    return 1.0 / float(np.median(positive)) if positive.size else 1.0


def normalize(K: np.ndarray) -> np.ndarray:
    """Unit feature norm; rows with a zero diagonal (no features) stay zero."""
    d = np.sqrt(np.clip(np.diag(K), 0.0, None))
    scale = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0)
    return K * scale[:, None] * scale[None, :]


def center(K: np.ndarray) -> np.ndarray:
    """Centre the implicit features: H K H."""
    row = K.mean(axis=0, keepdims=True)
    col = K.mean(axis=1, keepdims=True)
    return K - row - col + K.mean()


def nystroem_features(F: np.ndarray, n_landmarks: int = 300, random_state: int = 0) -> np.ndarray:
    """Explicit features Φ with Φ Φᵀ ≈ the RBF kernel of the standardised rows of ``F``.

    Φ = K(F, L) K(L, L)^{-1/2} for landmarks L (all rows when there are at
    most ``n_landmarks``, then Φ Φᵀ is the kernel exactly). A regression on Φ
    is kernel ridge regression, so priors built from it can be non-linear in
    the features, at a cost linear in the number of entities.
    """
    F = np.asarray(F, dtype=np.float64)
    std = F.std(axis=0)
    F = (F - F.mean(axis=0)) / np.where(std > 0, std, 1.0)
    gamma = median_gamma(F)
    if len(F) > n_landmarks:
        landmarks = F[np.random.default_rng(random_state).choice(len(F), n_landmarks, replace=False)]
    else:
        landmarks = F
    K_ll = kernel_matrix(landmarks, kind="rbf", gamma=gamma)
    values, vectors = np.linalg.eigh(K_ll)
    keep = values > 1e-8 * values.max()
    inv_sqrt = vectors[:, keep] / np.sqrt(values[keep])
    return kernel_matrix(F, landmarks, kind="rbf", gamma=gamma) @ inv_sqrt
