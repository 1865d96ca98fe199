"""KGHA: Kernel Generalized Homogeneity Analysis for tables with missing cells.

A table of n objects × J variables (categorical or continuous) with holes is
explained by low-rank object scores X (n × p) shared by every variable. Each
variable j is a *block* with a kernel K_j on the objects where it is
observed: the indicator kernel G_j G_jᵀ for a categorical variable (one
column per category), an RBF kernel on the standardised value for a
continuous one. The objective is homogeneity analysis with missing data
treated passively (Gifi's "missing passive": a hole constrains nothing):

    σ(X) = Σ_j  min_{A_j} ‖M_j X − K_j A_j‖² + λ tr(A_jᵀ K_j A_j)
         = tr(Xᵀ (D − S) X),      S = Σ_j K_j (K_j + λI)⁻¹  (embedded, zero off M_j)

with M_j the rows where j is observed and D = Σ_j M_j (how many variables an
object has), subject to Xᵀ D X = n I and 1ᵀ D X = 0 (no trivial solution).
The minimiser is the top-p generalised eigenvectors of S x = μ D x, computed
exactly with one symmetric eigendecomposition.

Why this is the seed's KGHA (section 3.2.2): for categorical blocks with
λ → 0, K_j (K_j + λI)⁻¹ is the projector G_j (G_jᵀG_j)⁻¹G_jᵀ and the problem
is classical homogeneity analysis (HOMALS) with missing passive; continuous
variables enter through kernels, which is the "generalisation to continuous
variables" and its kernelisation; and XXᵀ is a low-rank output kernel learned
jointly for all variables with the ridge λ as the regulariser of every
heterogeneous block — "low-rank output kernel learning with regularization
over heterogeneous blocks".

Filling the holes: a categorical cell takes the category whose quantification
(the kernel embedding of the scores of its objects, the RKHS form of HOMALS's
category centroid) is nearest to the object's score, with that category's
share of the kernel mass as confidence; a continuous
cell takes the block's reconstruction, the kernel-weighted mean of the
variable over the scores, with the variable's leave-one-out R² as confidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, _fit_context
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from roar.learners.kernels import kernel_matrix


def _is_missing(value: Any) -> bool:
    if value is None:
        return True
    try:
        return bool(value != value)  # NaN, pd.NA raise or compare unequal to themselves
    except (TypeError, ValueError):
        return True


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)


class KGHA(BaseEstimator):
    """Fill the missing cells of a mixed categorical/continuous table.

    ``fit`` learns low-rank object scores shared by every column from the
    observed cells (see the module docstring); ``complete`` fills the holes,
    each with a confidence.

    Parameters
    ----------
    categorical : sequence of column names or indexes, or None, default=None
        The categorical columns (names for a DataFrame, else indexes). None:
        every column holding anything but numbers (booleans count as
        categorical).
    n_components : int or "auto", default="auto"
        Dimension p of the object scores; "auto" chooses it by masking a
        tenth of the observed cells and scoring their reconstruction.
    max_components : int, default=10
        Upper bound of p for "auto".
    ridge : float, default=0.1
        λ, the regulariser of every block.
    random_state : int or None, default=None
        Seeds the cells masked by "auto".

    Attributes
    ----------
    columns_ : list
        The table's column names (indexes for an array).
    categorical_ : ndarray of shape (n_columns,) of bool
        Which columns are categorical.
    categories_ : dict
        Column index → its observed categories, sorted.
    n_features_in_ : int
        Number of columns of the table.
    n_components_ : int
        The p in use (chosen or given).
    object_scores_ : ndarray of shape (n_objects, n_components_)
        The objects' scores X.
    eigenvalues_ : ndarray of shape (n_components_,)
        The generalised eigenvalues of the kept dimensions.
    observed_ : ndarray of shape (n_objects, n_columns) of bool
        Which cells were observed in ``fit``.
    values_ : ndarray of shape (n_objects, n_columns)
        The fitted table.

    See Also
    --------
    sklearn.impute.KNNImputer : fills numeric holes from the nearest rows.
    sklearn.impute.IterativeImputer : one regression per column, in turns.

    Examples
    --------
    >>> from roar.learners import KGHA
    >>> table = [["red", 1.0], ["red", 1.1], ["blue", 5.0], ["blue", 5.2], [None, 5.1], ["red", None]]
    >>> filled, confidence = KGHA(n_components=1, random_state=0).fit(table).complete()
    >>> filled[4, 0], round(float(filled[5, 1]))
    ('blue', 1)
    """

    _parameter_constraints: ClassVar[dict] = {
        "categorical": ["array-like", None],
        "n_components": [Interval(Integral, 1, None, closed="left"), StrOptions({"auto"})],
        "max_components": [Interval(Integral, 1, None, closed="left")],
        "ridge": [Interval(Real, 0, None, closed="neither")],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    def __init__(
        self,
        categorical: Sequence[Any] | None = None,
        n_components: int | str = "auto",
        max_components: int = 10,
        ridge: float = 0.1,
        random_state: int | None = None,
    ) -> None:
        self.categorical = categorical
        self.n_components = n_components
        self.max_components = max_components
        self.ridge = ridge
        self.random_state = random_state

    # ------------------------------------------------------------------ input
    def _table(self, T: Any) -> tuple[np.ndarray, list[Any]]:
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - pandas is a dependency
            pd = None
        if pd is not None and isinstance(T, pd.DataFrame):
            columns = list(T.columns)
            values = T.astype(object).to_numpy()
        else:
            values = np.asarray(T, dtype=object)
            columns = list(range(values.shape[1])) if values.ndim == 2 else []
        if values.ndim != 2:
            raise ValueError(f"the table must be 2-D, got shape {values.shape}")
        if values.shape[0] < 2 or values.shape[1] < 1:
            raise ValueError("the table needs at least two rows and one column")
        return values, columns

    def _kinds(self, values: np.ndarray, columns: list[Any]) -> np.ndarray:
        n_cols = values.shape[1]
        if self.categorical is None:
            kinds = []
            for j in range(n_cols):
                present = [v for v in values[:, j] if not _is_missing(v)]
                kinds.append(not all(_is_number(v) for v in present))
            return np.array(kinds)
        chosen = np.zeros(n_cols, dtype=bool)
        for name in self.categorical:
            if name in columns:
                chosen[columns.index(name)] = True
            elif isinstance(name, int | np.integer) and 0 <= name < n_cols:
                chosen[int(name)] = True
            else:
                raise ValueError(f"categorical column {name!r} is not in the table")
        return chosen

    # ------------------------------------------------------------------ fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, T: Any, y: Any = None) -> KGHA:
        """Learn object scores and block quantifications from the observed cells of ``T``.

        Parameters
        ----------
        T : array-like or DataFrame of shape (n_objects, n_columns)
            The table; a missing cell is None or NaN.
        y : None
            Ignored (scikit-learn's unsupervised signature).

        Returns
        -------
        self : KGHA
            The fitted estimator.
        """
        values, columns = self._table(T)
        self.columns_ = columns
        self.categorical_ = self._kinds(values, columns)
        observed = np.array([[not _is_missing(v) for v in row] for row in values])
        if not observed.any():
            raise ValueError("the table has no observed cell")
        for j in np.flatnonzero(~self.categorical_):
            for v in values[observed[:, j], j]:
                if not _is_number(v) or not np.isfinite(float(v)):
                    raise ValueError(f"column {columns[j]!r} is continuous but holds {v!r}")
        self.n_features_in_ = values.shape[1]
        self._encode(values, observed)
        S = self._smoother_sum(observed)
        order, eigvecs, scale = self._eigen(S, observed)
        if self.n_components == "auto":
            self.n_components_ = self._choose_components(values, observed)
        else:
            self.n_components_ = int(self.n_components)
        p = min(self.n_components_, eigvecs.shape[1])
        self.object_scores_ = self._scores(eigvecs[:, :p], order[:p], scale)
        self.eigenvalues_ = order[:p]
        self._fit_quantifications(observed)
        self.observed_ = observed
        self.values_ = values
        return self

    def _encode(self, values: np.ndarray, observed: np.ndarray) -> None:
        self.categories_: dict[int, list[Any]] = {}
        self._codes: dict[int, np.ndarray] = {}
        self._numbers: dict[int, np.ndarray] = {}
        self._moments: dict[int, tuple[float, float]] = {}
        for j in range(values.shape[1]):
            rows = observed[:, j]
            if self.categorical_[j]:
                present = values[rows, j]
                cats = sorted(set(present.tolist()), key=lambda v: (str(type(v)), v))
                index = {c: i for i, c in enumerate(cats)}
                codes = np.full(len(values), -1)
                codes[rows] = [index[v] for v in present]
                self.categories_[j] = cats
                self._codes[j] = codes
            else:
                v = np.full(len(values), np.nan)
                v[rows] = values[rows, j].astype(np.float64)
                # a column whose cells are all hidden (a fold held out its only one) has no moments: it predicts 0
                mean, std = (float(np.nanmean(v)), float(np.nanstd(v)) or 1.0) if rows.any() else (0.0, 1.0)
                self._moments[j] = (mean, std)
                self._numbers[j] = (v - mean) / std

    def _block_kernel(self, j: int, rows: np.ndarray) -> np.ndarray:
        if self.categorical_[j]:
            codes = self._codes[j][rows]
            return (codes[:, None] == codes[None, :]).astype(np.float64)
        v = self._numbers[j][rows][:, None]
        return kernel_matrix(v, kind="rbf", gamma=0.5) + 1.0  # + 1: constants are reproduced

    def _smoother_sum(self, observed: np.ndarray) -> np.ndarray:
        n = observed.shape[0]
        S = np.zeros((n, n))
        for j in range(observed.shape[1]):
            rows = np.flatnonzero(observed[:, j])
            if len(rows) == 0:
                continue
            K = self._block_kernel(j, rows)
            # K (K + λI)^-1, symmetric: via the eigendecomposition of K
            w, V = np.linalg.eigh(K)
            w = np.clip(w, 0.0, None)
            smoother = (V * (w / (w + self.ridge))) @ V.T
            S[np.ix_(rows, rows)] += smoother
        return S

    def _eigen(self, S: np.ndarray, observed: np.ndarray):
        """Top generalised eigenvectors of S x = μ D x without the trivial constant solution."""
        d = observed.sum(axis=1).astype(np.float64)
        active = d > 0
        inv_sqrt = np.zeros_like(d)
        inv_sqrt[active] = 1.0 / np.sqrt(d[active])
        M = S * inv_sqrt[:, None] * inv_sqrt[None, :]
        trivial = np.sqrt(d)
        trivial /= np.linalg.norm(trivial)
        P = np.eye(len(d)) - np.outer(trivial, trivial)
        M = P @ M @ P
        w, V = np.linalg.eigh((M + M.T) / 2)
        top = np.argsort(w)[::-1][: max(1, min(self.max_components, len(d) - 1))]
        n_active = max(int(active.sum()), 1)
        return w[top], V[:, top], inv_sqrt * np.sqrt(n_active)

    @staticmethod
    def _scores(vectors: np.ndarray, eigenvalues: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """Object scores, each dimension weighted by its eigenvalue (its discrimination measure).

        Normalised HOMALS scores give every dimension unit variance; weighting
        by μ_k makes distances, and so the nearest-quantification rule, listen
        to the dimensions that many variables agree on rather than to noise.
        """
        return vectors * scale[:, None] * np.clip(eigenvalues, 0.0, None)[None, :]

    def _fit_quantifications(self, observed: np.ndarray) -> None:
        """Per block: the quantification that maps object scores back to the variable.

        A category's quantification is the kernel embedding of the scores of
        its objects, μ_c = Σ_{i∈c} k(x_i, ·) — the RKHS version of HOMALS's
        category centroid, which for a category shared by two separate clusters
        of objects would sit between them and fit neither. A cell takes the
        category whose quantification is closest in direction to k(x, ·), with
        probability ⟨k(x, ·), μ_c⟩ / Σ_c' ⟨k(x, ·), μ_c'⟩. A continuous block is
        reconstructed the same way, as the kernel-weighted mean of its values
        over the scores (Nadaraya–Watson). The RBF width
        of each block is chosen by exact leave-one-out likelihood (categorical)
        or error (continuous).
        """
        X = self.object_scores_
        base = _median_gamma(X)
        self._blocks: dict[int, dict[str, Any]] = {}
        for j in range(observed.shape[1]):
            rows = np.flatnonzero(observed[:, j])
            D = _sq(X[rows], X[rows])
            if self.categorical_[j]:
                self._blocks[j] = _fit_categorical_block(D, self._codes[j][rows], len(self.categories_[j]), base)
            else:
                self._blocks[j] = _fit_continuous_block(D, self._numbers[j][rows], base)
            self._blocks[j]["rows"] = rows

    def _choose_components(self, values: np.ndarray, observed: np.ndarray) -> int:
        """Mask a tenth of the observed cells, refit, pick the p that reconstructs them best."""
        rng = np.random.default_rng(self.random_state)
        cells = np.argwhere(observed)
        held = cells[rng.random(len(cells)) < 0.1]
        if len(held) == 0:
            return 2
        mask = observed.copy()
        mask[held[:, 0], held[:, 1]] = False
        probe = KGHA(self.categorical, n_components=1, max_components=self.max_components, ridge=self.ridge)
        probe.categorical_ = self.categorical_
        probe.columns_ = self.columns_
        masked = values.copy()
        masked[~mask] = None
        probe._encode(masked, mask)
        eigenvalues, vecs, scale = probe._eigen(probe._smoother_sum(mask), mask)
        best_p, best_score = 1, -np.inf
        for p in range(1, vecs.shape[1] + 1):
            probe.object_scores_ = probe._scores(vecs[:, :p], eigenvalues[:p], scale)
            probe._fit_quantifications(mask)
            filled, _ = probe._fill(masked, mask)
            score = _reconstruction_score(values, filled, held, self.categorical_, probe._moments)
            if score > best_score + 1e-9:
                best_p, best_score = p, score
        return best_p

    # ------------------------------------------------------------------ complete
    def complete(self, T: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Fill every missing cell of ``T`` (default: the table given to fit).

        Returns ``(filled, confidence)``, two arrays of T's shape; confidence
        is NaN where the cell was observed. ``T`` must be the fitted table or
        one with the same rows and observed cells filled in differently only
        where they were missing (the object scores belong to the fitted rows).
        """
        check_is_fitted(self, "object_scores_")
        if T is None:
            values, observed = self.values_, self.observed_
        else:
            values, _ = self._table(T)
            if values.shape != self.values_.shape:
                raise ValueError(f"the table has shape {values.shape}, the fitted one {self.values_.shape}")
            observed = np.array([[not _is_missing(v) for v in row] for row in values])
        return self._fill(values, observed)

    def _fill(self, values: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = self.object_scores_
        filled = values.copy()
        confidence = np.full(values.shape, np.nan)
        for j in range(values.shape[1]):
            rows = np.flatnonzero(~observed[:, j])
            if len(rows) == 0:
                continue
            block = self._blocks[j]
            if self.categorical_[j] and block["k"] == 0:
                continue  # no category of this column was observed (a probe can hide them all): nothing to say
            K = np.exp(-block["gamma"] * _sq(X[rows], X[block["rows"]]))
            if self.categorical_[j]:
                proba = _category_proba(K, block)
                best = proba.argmax(axis=1)
                cats = self.categories_[j]
                filled[rows, j] = [cats[b] for b in best]
                confidence[rows, j] = proba[np.arange(len(rows)), best]
            else:
                mean, std = self._moments[j]
                estimate = (K @ block["values"] + 1e-9 * block["offset"]) / (K.sum(axis=1) + 1e-9)
                filled[rows, j] = estimate * std + mean
                confidence[rows, j] = block["r2"]
        return filled, confidence

    def fit_complete(self, T: Any) -> tuple[np.ndarray, np.ndarray]:
        """``fit(T).complete()``: the filled table and the confidence of every filled cell."""
        return self.fit(T).complete()


GAMMA_GRID = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)


def _sq(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    sq = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
    return np.maximum(sq, 0.0)


def _median_gamma(X: np.ndarray) -> float:
    D = _sq(X, X)
    positive = D[np.triu_indices(len(X), 1)]
    positive = positive[positive > 1e-12]
    return 1.0 / float(np.median(positive)) if positive.size else 1.0


def _category_proba_from_kernel(K: np.ndarray, codes: np.ndarray, k: int, exclude_self: bool) -> np.ndarray:
    """P(c | x) ∝ ⟨k(x, ·), Σ_{i∈c} k(x_i, ·)⟩ + ε: how much of the kernel mass near x lies in category c."""
    onehot = np.zeros((len(codes), k))
    onehot[np.arange(len(codes)), codes] = 1.0
    mass = K @ onehot
    if exclude_self:  # leave-one-out: an object does not vote for its own category
        mass -= onehot * np.diag(K)[:, None]
    frequencies = onehot.mean(0) if len(codes) else np.full(k, 1.0 / k)  # a fold may hold none of its cells
    mass += 1e-9 + 1e-6 * frequencies[None, :]  # far from every object: fall back on the frequencies
    return mass / mass.sum(axis=1, keepdims=True)


def _fit_categorical_block(D: np.ndarray, codes: np.ndarray, k: int, base: float) -> dict[str, Any]:
    if len(codes) == 0:  # no observed cell of this column (a cross-validation fold can leave it empty)
        return {"gamma": base, "nll": float("nan"), "codes": codes, "k": k}
    best: dict[str, Any] | None = None
    for factor in GAMMA_GRID:
        gamma = factor * base
        proba = _category_proba_from_kernel(np.exp(-gamma * D), codes, k, exclude_self=True)
        nll = float(-np.log(proba[np.arange(len(codes)), codes]).mean())
        if best is None or nll < best["nll"]:
            best = {"gamma": gamma, "nll": nll, "codes": codes, "k": k}
    assert best is not None
    return best


def _category_proba(K: np.ndarray, block: dict[str, Any]) -> np.ndarray:
    return _category_proba_from_kernel(K, block["codes"], block["k"], exclude_self=False)


def _fit_continuous_block(D: np.ndarray, v: np.ndarray, base: float) -> dict[str, Any]:
    """Kernel-weighted mean of the (standardised) variable over the scores; width by leave-one-out error.

    The continuous twin of the categorical rule: the value is read off the
    kernel mass of the objects near x, v̂(x) = Σ_i k(x, x_i) v_i / Σ_i k(x, x_i).
    """
    best: dict[str, Any] | None = None
    offset = float(v.mean())
    for factor in GAMMA_GRID:
        gamma = factor * base
        K = np.exp(-gamma * D)
        np.fill_diagonal(K, 0.0)  # leave-one-out
        fitted = (K @ v + 1e-9 * offset) / (K.sum(axis=1) + 1e-9)
        error = float(np.mean((v - fitted) ** 2))
        if best is None or error < best["error"]:
            r2 = 1.0 - error / v.var() if v.var() > 0 else 0.0
            best = {"gamma": gamma, "values": v, "offset": offset, "error": error, "r2": float(np.clip(r2, 0, 1))}
    assert best is not None
    return best


def _reconstruction_score(values, filled, held, categorical, moments) -> float:
    """Mean over held-out cells of: 1 if a categorical cell is right, R²-like 1 − z-error² if continuous."""
    scores = []
    for i, j in held:
        if categorical[j]:
            scores.append(float(filled[i, j] == values[i, j]))
        else:
            std = moments.get(j, (0.0, 1.0))[1]
            error = (float(filled[i, j]) - float(values[i, j])) / std
            scores.append(1.0 - min(error**2, 4.0))
    return float(np.mean(scores))
