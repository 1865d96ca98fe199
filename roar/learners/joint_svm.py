"""Joint SVM: all labels of a multi-label problem learned as one linear operator, at the cost of one problem.

Both losses learn one operator W from the input feature space to the output
space, with the joint SVM's single regulariser ½‖W‖² (the papers' eq. 10–11,
typos fixed), labels coded ±1:

* ``loss="hinge"`` — the paper's joint SVM / max-margin regression,

      min ½‖W‖² + C Σ_i ξ_i   s.t.  ⟨ψ(y_i), W φ(x_i)⟩ ≥ 1 − ξ_i,  ξ_i ≥ 0,

  one constraint per *sample*. Its dual is the shared max-margin core with
  Q = K_x ∘ K_ψ (eq. 12, with the ½ the print drops): n variables however
  many labels. The price is one multiplier α_i per sample shared by every
  label, W = Σ_i α_i ψ(y_i) φ(x_i)ᵀ: the constraint is met as soon as the
  *average* margin over the labels is 1, so a label a sample gets wrong costs
  nothing while the others are right. On the MULAN sets this loses to one
  SVM per label (see docs/learners.md).
* ``loss="squared"`` (default) — the same operator fitted by least squares in
  the output space (the LS-SVM loss on the whole output vector),

      min ½‖W‖² + (C/2) Σ_i ‖ψ(y_i) − W φ(x_i) − b‖²,

  whose solution W = (Y − 1bᵀ)ᵀ(K_c + I/C)⁻¹Φ_c (centred) still comes from
  one n × n (or d × d) system shared by all labels, but gives every label its
  own coefficients. One eigendecomposition of the centred Gram matrix serves
  every C and gives exact leave-one-out predictions in closed form, so the
  input kernel, its width and C are chosen by leave-one-out on the training
  data for one eigendecomposition per candidate kernel. An unknown label (NaN) is left out of the
  loss by EM: filled with the current prediction and refitted until the fill
  stops moving, whose fixed point is the least-squares solution on the known
  entries alone.

Decoding (``loss="squared"``): the regression output estimates 2 P(y=1|x) − 1.
Micro-F1 is maximised by one threshold shared by all labels on calibrated
scores (Lipton, Elkan & Narayanaswamy 2014: the optimal threshold is the same
for every label, half the optimal F1), so one threshold is chosen on the
leave-one-out predictions, together with whether each sample gets at least
its best label. Per-label thresholds (``decoding="per_label"``) suit macro-F1
but overfit labels with few positives. ``predict_proba`` is Platt-scaled per
label on the leave-one-out predictions.

Decoding (``loss="hinge"``): the decision values f(x) = Q Σ_i α_i y_i K(x_i, x)
with per-label thresholds on leave-one-out values, or the neighbour label
transfer of eq. (15), which averages the label vectors of the K training
samples with the largest weights w_j = Σ_i α_i K(x_i, x) K_ψ(y_i, y_j).
"""

from __future__ import annotations

import functools
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.special import expit
from sklearn.base import BaseEstimator, _fit_context
from sklearn.utils import ClassifierTags
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import ThreadpoolController

from roar.learners.mmr import HadamardKernel, solve_dual

ODDS_WEIGHTS = (0.0, 0.5, 1.0)
# samples the odds-ratio weight is chosen on: three probe fits must cost a fraction of the real one;
# 500 chose a worse weight on the 150-label benchmark (micro-F1 0.014 vs 0.061) for little time saved
PROBE_SIZE = 1000
# C of the squared loss, on a kernel scaled to unit mean (centred) diagonal: half-decades, from a ridge
# far stronger than the data (every label at its mean) to one that interpolates the training set
C_GRID = tuple(10.0 ** np.arange(-2.5, 2.01, 0.5))
# RBF widths as multiples of 1 / (d · var X), scikit-learn's "scale": a factor 4 either side of it
GAMMA_FACTORS = (0.25, 1.0, 4.0)
# above MAX_EXACT samples an RBF kernel is approximated by Nyström features on LANDMARKS random samples:
# an exact eigendecomposition costs O(n³), the approximation O(n m²) per kernel width tried
MAX_EXACT = 2000
LANDMARKS = 1000
# the leave-one-out predictions that choose C, the kernel and the threshold are scored on a random
# subset of the rows (an unbiased estimate of the full criterion): at most MAX_SCORED_ROWS, and fewer
# with many labels, since the criterion pools every (row, label) entry and its noise depends on their
# number; this keeps the choice cheap with many labels. The model itself is fitted on every row.
MAX_SCORED_ROWS = 3000
MAX_SCORED_ENTRIES = 500_000
MIN_SCORED_ROWS = 1000
EM_TOL = 1e-4
EM_MAX_ITER = 100
# BLAS threads during fit. The factorisations here are of matrices of at most a few thousand rows, where
# OpenBLAS's second thread gains little on an idle machine; on cores shared with other work its spinning
# threads wait for each other, and a fit took 3-10x longer with two threads than with one (medical, 5 fits
# under a load of 8 on 2 cores: 139-1368 ms against 43-135 ms; enron: 4.2-9.6 s against 0.7-1.6 s)
BLAS_THREADS = 1
# a sparse input at least this dense is multiplied as a dense array: BLAS beats the sparse kernels long
# before the matrix is full (enron, 8 % non-zero: Xᵀ X in 0.7 s sparse, a fraction of that dense)
DENSE_ENOUGH = 0.02
MAX_DENSIFIED = 30_000_000  # entries (240 MB): above this the sparse product is kept whatever the density
# eigenvalues below this fraction of the largest are rounding noise of a single-precision decomposition
SINGLE_RANK_TOL = 1e-6


@functools.cache
def _blas() -> ThreadpoolController:
    """The process's thread pools, inspected once: a fresh inspection reads the loaded libraries (≈ 10 ms)."""
    return ThreadpoolController()


def _check_Y(Y: Any, n: int) -> np.ndarray:
    if Y is None:
        raise ValueError("JointSVM requires y to be passed, but the target y is None")
    B = np.asarray(Y, dtype=np.float64)
    if B.ndim == 1:
        B = B[:, None]
    if B.ndim != 2 or len(B) != n:
        raise ValueError(f"Y must be an (n, T) array with n = {n} rows, got shape {B.shape}")
    known = ~np.isnan(B)
    if not np.all(np.isin(B[known], (0.0, 1.0))):
        raise ValueError("Y must hold 0, 1 or NaN (unknown)")
    return B


def _gram(A, B) -> np.ndarray:
    """A Bᵀ as a dense array, for dense or sparse inputs."""
    G = _densified(A) @ _densified(B).T
    return G.toarray() if sp.issparse(G) else np.asarray(G)


def _densified(A):
    """A sparse matrix dense enough for BLAS to multiply it faster as a dense array, as one; else A itself."""
    if sp.issparse(A) and A.nnz >= DENSE_ENOUGH * A.shape[0] * A.shape[1] and A.shape[0] * A.shape[1] <= MAX_DENSIFIED:
        return A.toarray()
    return A


def _row_norms2(A) -> np.ndarray:
    return np.asarray(A.multiply(A).sum(axis=1)).ravel() if sp.issparse(A) else (A * A).sum(axis=1)


def _scale_gamma(X) -> float:
    """scikit-learn's ``gamma="scale"``, 1 / (d · var X), also for sparse X."""
    n, d = X.shape
    if sp.issparse(X):
        mean = X.sum() / (n * d)
        var = X.multiply(X).sum() / (n * d) - mean**2
    else:
        var = X.var()
    return 1.0 / (d * var) if var > 0 else 1.0


class JointSVM(BaseEstimator):
    """Multi-label classification with one optimisation for all labels.

    The squared loss (default) learns every label from one shared linear
    system, choosing the kernel, its width, C and the decoding by exact
    leave-one-out on the training data; the hinge loss is the paper's joint
    SVM. See the module docstring for the models and the decoding rules.

    Parameters
    ----------
    loss : {"squared", "hinge"}, default="squared"
        "squared": the least-squares joint SVM, every label its own
        coefficients from one shared system. "hinge": the paper's joint SVM,
        one multiplier per sample.
    kernel : {"auto", "rbf", "linear", "polynomial", "precomputed"}, default="auto"
        Input kernel; with "precomputed", X is K(X, X_train). "auto" with the
        squared loss: linear for sparse X (bag-of-words and indicator data,
        where an RBF would densify them), linear or RBF chosen by
        leave-one-out for dense X; with the hinge loss: RBF.
    C : float or "auto", default="auto"
        Regularisation (larger fits the training data more closely). "auto":
        chosen by leave-one-out from ``C_GRID`` with the squared loss; the
        paper's C = 1 with the hinge.
    gamma : float, "auto" or "scale", default="auto"
        RBF width. "scale" is 1 / (d · var X); "auto" is chosen by
        leave-one-out among ``GAMMA_FACTORS`` times "scale" with the squared
        loss, and "scale" with the hinge.
    degree : int, default=2
        Degree of the polynomial input kernel.
    coef0 : float, default=1.0
        Constant of the polynomial input kernel.
    output_kernel : {"linear", "odds_ratio", "polynomial"}, default="linear"
        Hinge only. The squared loss uses the linear output kernel, which its
        operator learns implicitly (section 4.1 of the paper).
    output_degree : int, default=2
        Degree of the polynomial output kernel.
    odds_weight : float or "auto", default="auto"
        Hinge with the odds-ratio output kernel: weight of the
        (max-normalised) log odds ratios next to the identity (0 is the plain
        joint SVM); "auto" chooses among 0, 0.5 and 1 by leave-one-out label
        transfer.
    center_outputs : bool, default=True
        Hinge: centre each label's ±1 code by its training mean, so rare and
        frequent labels weigh alike in the output kernel.
    bias : float, default=1.0
        Hinge: constant added to the input kernel (a regularised bias).
    decoding : {"auto", "shared", "per_label", "transfer"}, default="auto"
        "shared" (squared; what "auto" means there): one threshold for all
        labels, and at least one label per sample when that helps, both
        chosen on leave-one-out predictions. "per_label": each label's
        F1-optimal threshold on held-out values. "transfer" (hinge; what
        "auto" means there): eq. (15) neighbour label transfer.
    n_neighbors : int, default=10
        K of eq. (15).
    cv : int or None, default=None
        Hinge: None takes thresholds and calibration from leave-one-out
        decision values (the standard SVM approximation, free); an integer
        from that many refitted folds.
    tol : float, default=1e-2
        Hinge: the dual solver stops when the largest KKT violation is below.
    max_sweeps : int, default=500
        Hinge: the dual solver's limit on sweeps over all variables.
    random_state : int or None, default=None
        Seeds the solver's coordinate order and the subsets used for model
        choice.

    Attributes
    ----------
    n_features_in_ : int
        Number of input columns seen in ``fit``.
    n_labels_ : int
        Number of labels T (of classes, for a 1-D ``y``).
    classes_ : ndarray of shape (n_classes,) or None
        The classes of a 1-D ``y`` (one of them per sample, learnt as one
        label each); None for a label matrix.
    kernel_ : str
        The input kernel in use (chosen or given).
    gamma_ : float or None
        The RBF width in use; None for other kernels.
    C_ : float
        The C in use (chosen or given).
    cv_scores_ : dict
        Squared loss: leave-one-out micro-F1 of every (kernel, gamma, C) tried.
    thresholds_ : ndarray of shape (n_labels,)
        Per-label decision thresholds on ``decision_function``.
    at_least_one_ : bool
        Whether every sample is given at least its highest-scoring label.
    alpha_ : ndarray of shape (n_samples,)
        Hinge: the dual solution.

    See Also
    --------
    sklearn.multiclass.OneVsRestClassifier : one independent classifier per label.
    sklearn.linear_model.RidgeClassifier : the squared loss with a linear kernel and a fixed C.

    Examples
    --------
    >>> from sklearn.datasets import make_multilabel_classification
    >>> from roar.learners import JointSVM
    >>> X, Y = make_multilabel_classification(n_samples=120, n_classes=4, random_state=0)
    >>> model = JointSVM(random_state=0).fit(X[:100], Y[:100])
    >>> model.predict(X[100:]).shape
    (20, 4)
    >>> bool(((model.predict_proba(X[100:]) >= 0) & (model.predict_proba(X[100:]) <= 1)).all())
    True
    """

    _parameter_constraints: ClassVar[dict] = {
        "loss": [StrOptions({"squared", "hinge"})],
        "kernel": [StrOptions({"auto", "rbf", "linear", "polynomial", "precomputed"})],
        "C": [Interval(Real, 0, None, closed="neither"), StrOptions({"auto"})],
        "gamma": [Interval(Real, 0, None, closed="neither"), StrOptions({"auto", "scale"})],
        "degree": [Interval(Integral, 1, None, closed="left")],
        "coef0": [Real],
        "output_kernel": [StrOptions({"linear", "odds_ratio", "polynomial"})],
        "output_degree": [Interval(Integral, 1, None, closed="left")],
        "odds_weight": [Interval(Real, 0, None, closed="left"), StrOptions({"auto"})],
        "center_outputs": ["boolean"],
        "bias": [Interval(Real, 0, None, closed="left")],
        "decoding": [StrOptions({"auto", "shared", "per_label", "transfer"})],
        "n_neighbors": [Interval(Integral, 1, None, closed="left")],
        "cv": [Interval(Integral, 2, None, closed="left"), None],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "max_sweeps": [Interval(Integral, 1, None, closed="left")],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    def __init__(
        self,
        loss: str = "squared",
        kernel: str = "auto",
        C: float | str = "auto",
        gamma: float | str = "auto",
        degree: int = 2,
        coef0: float = 1.0,
        output_kernel: str = "linear",
        output_degree: int = 2,
        odds_weight: float | str = "auto",
        center_outputs: bool = True,
        bias: float = 1.0,
        decoding: str = "auto",
        n_neighbors: int = 10,
        cv: int | None = None,
        tol: float = 1e-2,
        max_sweeps: int = 500,
        random_state: int | None = None,
    ) -> None:
        self.loss = loss
        self.kernel = kernel
        self.C = C
        self.gamma = gamma
        self.degree = degree
        self.coef0 = coef0
        self.output_kernel = output_kernel
        self.output_degree = output_degree
        self.odds_weight = odds_weight
        self.center_outputs = center_outputs
        self.bias = bias
        self.decoding = decoding
        self.n_neighbors = n_neighbors
        self.cv = cv
        self.tol = tol
        self.max_sweeps = max_sweeps
        self.random_state = random_state

    # ------------------------------------------------------------------ fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any) -> JointSVM:
        """Learn the labels ``y`` of the rows of ``X``.

        Parameters
        ----------
        X : {array-like, sparse matrix} of shape (n_samples, n_features)
            Inputs, dense or sparse, or a precomputed (n_samples, n_samples)
            kernel.
        y : array-like of shape (n_samples, n_labels) or (n_samples,)
            A label matrix of 0, 1 or NaN (unknown: left out of the loss), or
            one class per sample (learnt as one 0/1 label per class).

        Returns
        -------
        self : JointSVM
            The fitted estimator.
        """
        self._check_combinations()
        X = validate_data(self, X, accept_sparse="csr", dtype=np.float64, ensure_min_samples=1)
        Y = self._label_matrix(y, X.shape[0])
        if self.kernel == "precomputed" and X.shape[0] != X.shape[1]:
            raise ValueError("a precomputed kernel must be square (n, n) at fit time")
        self.n_labels_ = Y.shape[1]
        self.X_fit_ = X
        counts = (~np.isnan(Y)).sum(axis=0)
        # a label never observed gets 0.5; one never seen positive, 0
        self._prior = np.divide(np.nansum(Y, axis=0), counts, out=np.full(Y.shape[1], 0.5), where=counts > 0)
        with _blas().limit(limits=BLAS_THREADS, user_api="blas"):
            if self.loss == "squared":
                self._fit_squared(X, Y)
            else:
                self._fit_hinge(X, Y)
        return self

    def _label_matrix(self, y: Any, n: int) -> np.ndarray:
        """The (n, T) matrix of 0/1/NaN to learn; a 1-D y of classes becomes one indicator column per class."""
        if y is None:
            raise ValueError("JointSVM requires y to be passed, but the target y is None")
        labels = np.asarray(y)
        self.classes_ = None
        if labels.ndim == 1:
            if len(labels) != n:
                raise ValueError(f"y must have n = {n} rows, got {len(labels)}")
            if labels.dtype.kind == "f" and np.isnan(labels).any():
                raise ValueError("a 1-D y holds one class per sample, not NaN; give unknown labels as NaN in a 2-D y")
            self.classes_, index = np.unique(labels, return_inverse=True)
            return np.eye(len(self.classes_))[index]
        return _check_Y(labels, n)

    def _check_combinations(self) -> None:
        """The rules that tie parameters together (each parameter alone is checked by its constraint)."""
        if self.loss == "squared" and self.output_kernel != "linear":
            raise ValueError("the squared loss uses the linear output kernel: leave output_kernel='linear'")
        allowed = ("auto", "shared", "per_label") if self.loss == "squared" else ("auto", "per_label", "transfer")
        if self.decoding not in allowed:
            raise ValueError(f"decoding must be one of {allowed} with loss='{self.loss}'")

    # ------------------------------------------------------------ squared loss
    def _fit_squared(self, X, Y: np.ndarray) -> None:
        """Choose (kernel, gamma, C) by exact leave-one-out, then the threshold and calibration on it."""
        rng = np.random.default_rng(self.random_state)
        n = X.shape[0]
        rows = min(MAX_SCORED_ROWS, max(MIN_SCORED_ROWS, MAX_SCORED_ENTRIES // Y.shape[1]))
        scored = np.sort(rng.permutation(n)[:rows])
        shared = self.decoding in ("auto", "shared")
        grid = C_GRID if self.C == "auto" else (float(self.C),)
        Ys = Y[scored]
        truth, known = Ys == 1, None if not np.isnan(Ys).any() else ~np.isnan(Ys)
        best, self.cv_scores_ = None, {}
        for kernel, gamma in self._candidate_kernels(X):
            self.kernel_, self.gamma_ = kernel, gamma
            basis, landmarks = self._basis(X, rng)
            for C, (f1, fit) in _scan_C(basis, Y, scored, grid, shared, truth, known).items():
                self.cv_scores_[(kernel, gamma, C)] = f1
                if best is None or f1 > best[0] + 1e-9:  # ties: the smaller C, the simpler kernel (tried first)
                    best = (f1, kernel, gamma, C, basis, landmarks, fit)
        assert best is not None, "the grid is never empty"
        _, self.kernel_, self.gamma_, self.C_, basis, (self.landmarks_, self.nystrom_), fit = best
        self._store_coefficients(basis, *_exact_fit(basis, Y, 1.0 / self.C_))
        self._fit_squared_decoding(fit.loo, Ys, shared)

    def _candidate_kernels(self, X) -> list[tuple[str, float | None]]:
        if self.kernel != "auto":
            kernel = self.kernel
        elif sp.issparse(X):
            kernel = "linear"
        else:
            kernel = "both"
        gammas: list[float | None] = [None]
        if kernel in ("rbf", "both"):
            scale = _scale_gamma(X)
            if isinstance(self.gamma, int | float):
                gammas = [float(self.gamma)]
            elif self.gamma == "scale":
                gammas = [scale]
            else:
                gammas = [scale * f for f in GAMMA_FACTORS]
        if kernel == "both":
            return [("linear", None)] + [("rbf", g) for g in gammas]
        return [(kernel, g) for g in (gammas if kernel == "rbf" else [None])]

    def _features(self, X):
        """Explicit features for the linear kernel and for Nyström-approximated RBF; None when kernel-only."""
        if self.kernel_ == "linear":
            return X
        if self.kernel_ == "rbf" and self.landmarks_ is not None:
            return self._kernel(X, self.landmarks_) @ self.nystrom_
        return None

    def _kernel(self, A, B) -> np.ndarray:
        if self.kernel_ == "precomputed":
            return np.asarray(A.toarray() if sp.issparse(A) else A)
        if self.kernel_ == "linear":
            return _gram(A, B)
        if self.kernel_ == "polynomial":
            return (_gram(A, B) / A.shape[1] + self.coef0) ** self.degree
        K = _gram(A, B)
        K *= 2.0
        K -= _row_norms2(A)[:, None]
        K -= _row_norms2(B)[None, :]
        np.minimum(K, 0.0, out=K)
        K *= self.gamma_
        return np.exp(K, out=K)

    def _basis(self, X, rng: np.random.Generator) -> tuple[_Basis, tuple[Any, np.ndarray | None]]:
        """The centred training inputs in the eigenbasis of their Gram matrix, and the Nyström landmarks if any.

        The primal form (features × features) is used when there are fewer
        features than samples, the dual (samples × samples) otherwise, so the
        eigendecomposition is of the smaller matrix.
        """
        n = X.shape[0]
        self.landmarks_ = self.nystrom_ = None
        if self.kernel_ == "rbf" and n > MAX_EXACT:
            self.landmarks_ = X[np.sort(rng.permutation(n)[:LANDMARKS])]
            values, vectors = np.linalg.eigh(self._kernel(self.landmarks_, self.landmarks_))
            keep = values > 1e-10 * values.max()
            self.nystrom_ = vectors[:, keep] / np.sqrt(values[keep])
        features = self._features(X)
        if features is not None and features.shape[1] < n:
            basis = _primal_basis(features)
        else:
            basis = _dual_basis(self._kernel(X, X))
        return basis, (self.landmarks_, self.nystrom_)

    def _store_coefficients(self, basis: _Basis, coef: np.ndarray, offsets: np.ndarray) -> None:
        """Keep what prediction needs: f(x) = m + (φ(x) − μ) W in the primal, m + k_c(x) A / scale in the dual."""
        self.label_offsets_ = offsets
        self.primal_ = basis.primal
        self.coef_ = coef
        self.center_ = basis.center
        self.kernel_col_mean_, self.kernel_mean_ = basis.col_mean, basis.total_mean
        self.scale_ = 1.0 if basis.primal else basis.scale

    def _fit_squared_decoding(self, loo: np.ndarray, Y: np.ndarray, shared: bool) -> None:
        T = Y.shape[1]
        if shared:
            truth, known = Y == 1, ~np.isnan(Y)
            plain, f1_plain = _best_shared_threshold(loo, truth, known)
            forced, f1_forced = _best_shared_threshold(loo, truth, known, at_least_one=True)
            self.at_least_one_ = f1_forced > f1_plain + 1e-9
            self.thresholds_ = np.full(T, forced if self.at_least_one_ else plain)
        else:
            self.at_least_one_ = False
            self.thresholds_ = _per_label_thresholds(loo, Y)
        usable = (Y == 1).any(axis=0) & (Y == 0).any(axis=0)  # seen both ways among the scored rows
        self.platt_ = _fit_platt(loo, Y, usable)

    def _squared_scores(self, X) -> np.ndarray:
        features = self._features(X)
        if self.primal_:
            return features @ self.coef_ - self.center_ @ self.coef_ + self.label_offsets_
        K = self._kernel(X, self.X_fit_)
        K = K - K.mean(axis=1, keepdims=True) - self.kernel_col_mean_[None, :] + self.kernel_mean_
        return (K / self.scale_) @ self.coef_ + self.label_offsets_

    # ------------------------------------------------------------ hinge loss
    def _fit_hinge(self, X, Y: np.ndarray) -> None:
        self.kernel_ = "rbf" if self.kernel == "auto" else self.kernel
        self.C_ = 1.0 if self.C == "auto" else float(self.C)
        self.gamma_ = _scale_gamma(X) if self.gamma in ("auto", "scale") else float(self.gamma)
        self.at_least_one_ = False
        self._transfer_decoding = self.decoding in ("auto", "transfer") or self.output_kernel == "polynomial"
        K = self._kernel(X, X)
        self.Y_fit_ = Y
        codes, self.label_means_ = self._codes(Y)
        self.odds_weight_ = self._choose_odds_weight(K, codes, Y)
        self.output_matrix_ = self._output_matrix(Y, self.odds_weight_)
        Kpsi = self._output_kernel(codes, codes)
        solution = self._solve(K, Kpsi)
        self.alpha_, self.solution_, self.codes_ = solution.alpha, solution, codes
        self.n_sweeps_ = solution.sweeps
        self._fit_hinge_decoding(K, Kpsi, codes, Y)

    def _codes(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """±1 codes, 0 where unknown, optionally centred per label over the known entries."""
        known = ~np.isnan(Y)
        pm = np.where(known, 2.0 * np.nan_to_num(Y) - 1.0, 0.0)
        means = np.zeros(Y.shape[1])
        if self.center_outputs:
            counts = known.sum(axis=0)
            means = np.divide(pm.sum(axis=0), counts, out=np.zeros(Y.shape[1]), where=counts > 0)
            pm = np.where(known, pm - means, 0.0)
        return pm, means

    def _choose_odds_weight(self, K: np.ndarray, codes: np.ndarray, Y: np.ndarray) -> float:
        """Pick the odds-ratio weight by leave-one-out label transfer on at most PROBE_SIZE training samples.

        The dependency structure helps on some problems and hurts on others
        (the papers' own finding), so it is chosen from the data: each
        candidate is fitted on the probe sample only, so the choice costs a
        fraction of the final fit. Ties go to the smaller weight, the simpler
        output kernel.
        """
        if self.output_kernel != "odds_ratio":
            return 0.0
        if self.odds_weight != "auto":
            return float(self.odds_weight)
        rng = np.random.default_rng(self.random_state)
        probe = np.sort(rng.permutation(len(K))[:PROBE_SIZE])
        K_p, codes_p, Y_p = K[np.ix_(probe, probe)], codes[probe], Y[probe]
        known = ~np.isnan(Y_p)
        truth = np.nan_to_num(Y_p) > 0.5
        everyone = np.arange(len(probe))
        best_weight, best_f1 = 0.0, -1.0
        for weight in ODDS_WEIGHTS:
            self.output_matrix_ = self._output_matrix(Y, weight)
            Kpsi = self._output_kernel(codes_p, codes_p)
            alpha = self._solve(K_p, Kpsi).alpha
            beta = K_p * alpha[None, :]
            beta += self.bias * alpha[None, :]
            beta[everyone, everyone] = 0.0  # leave the sample itself out
            weights = self._psi_weights(beta, codes_p, Kpsi)
            weights[everyone, everyone] = -np.inf
            predicted = self._transfer_from_weights(weights, Y_p) > 0.5
            tp = (predicted & truth & known).sum()
            f1 = 2 * tp / max((predicted & known).sum() + (truth & known).sum(), 1)
            if f1 > best_f1 + 1e-9:
                best_weight, best_f1 = weight, f1
        return best_weight

    def _output_matrix(self, Y: np.ndarray, weight: float = 0.0) -> np.ndarray:
        """Q of the odds-ratio kernel (eq. 20–23), PSD-projected; identity otherwise."""
        T = Y.shape[1]
        if self.output_kernel != "odds_ratio":
            return np.eye(T)
        known = ~np.isnan(Y)
        on = np.where(known, np.nan_to_num(Y), 0.0)
        off = np.where(known, 1.0 - np.nan_to_num(Y), 0.0)
        # Haldane-corrected co-occurrence counts over samples where both labels are known
        n11 = on.T @ on + 0.5
        n00 = off.T @ off + 0.5
        n10 = on.T @ off + 0.5
        n01 = off.T @ on + 0.5
        log_odds = np.log(n11 * n00 / (n10 * n01))
        scale = np.abs(log_odds[~np.eye(T, dtype=bool)]).max(initial=1.0)
        Q = weight * log_odds / scale  # off-diagonal dependencies in [-w, w]
        np.fill_diagonal(Q, 1.0)
        eigenvalues, vectors = np.linalg.eigh(Q)
        return (vectors * np.clip(eigenvalues, 0.0, None)) @ vectors.T

    def _output_kernel(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        T = A.shape[1]
        if self.output_kernel == "polynomial":
            K = A @ B.T
            K /= T
            K += 1.0
            return K**self.output_degree
        return (A @ (self.output_matrix_ / T)) @ B.T

    def _psi_weights(self, B: np.ndarray, codes: np.ndarray, Kpsi: np.ndarray) -> np.ndarray:
        """B @ K_ψ, through the low-rank factor codes · Q · codesᵀ / T for the linear output kernels."""
        if self.output_kernel == "polynomial":
            return B @ Kpsi
        return ((B @ codes) @ (self.output_matrix_ / codes.shape[1])) @ codes.T

    def _solve(self, K: np.ndarray, Kpsi: np.ndarray, alpha0: np.ndarray | None = None):
        n = K.shape[0]
        index = np.arange(n)
        kernel = HadamardKernel((K, Kpsi), (index, index), offset=self.bias)
        return solve_dual(
            kernel,
            q=1.0,
            C=self.C_,
            alpha0=alpha0,
            tol=self.tol,
            max_sweeps=self.max_sweeps,
            random_state=0 if self.random_state is None else int(self.random_state),
        )

    def _raw_scores(
        self, Kx: np.ndarray, alpha: np.ndarray, codes: np.ndarray, Kpsi_train: np.ndarray | None, Y: np.ndarray
    ):
        """Per-label decision values for inputs with kernel rows Kx (m, n_train)."""
        if self._transfer_decoding:
            return self._transfer(Kx, alpha, codes, Kpsi_train, Y)
        weighted = alpha[:, None] * codes
        f = Kx @ weighted + self.bias * weighted.sum(axis=0)  # Σ_i α_i y_i (K(x_i, x) + bias)
        return f @ self.output_matrix_

    def _transfer(self, Kx, alpha, codes, Kpsi_train, Y) -> np.ndarray:
        """Eq. (15): average the label vectors of the K training samples with the largest positive weights."""
        # w_j = Σ_i α_i β_i K_ψ(y_i, y_j) with β_i = K(x_i, x) + bias
        beta = Kx * alpha[None, :]
        beta += self.bias * alpha[None, :]
        return self._transfer_from_weights(self._psi_weights(beta, codes, Kpsi_train), Y)

    def _transfer_from_weights(self, weights: np.ndarray, Y: np.ndarray) -> np.ndarray:
        k = min(self.n_neighbors, weights.shape[1])
        top = np.argpartition(-weights, k - 1, axis=1)[:, :k]
        w = np.clip(np.take_along_axis(weights, top, axis=1), 0.0, None)
        labels = np.nan_to_num(Y, nan=0.5)[top]  # (m, k, T); an unknown label votes 0.5
        total = w.sum(axis=1, keepdims=True)
        mean = labels.mean(axis=1)
        return np.where(total > 0, (w[:, :, None] * labels).sum(axis=1) / np.where(total > 0, total, 1.0), mean)

    def _held_out_scores(self, K: np.ndarray, Kpsi: np.ndarray, codes: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Decision values of each training sample as if it had not been trained on.

        ``cv=None`` uses the classical leave-one-out approximation for SVMs:
        removing sample i removes its term α_i (K_ii + bias) from the expansion
        (exact for non-support vectors, first order for the rest), which costs
        nothing beyond the fit. An integer ``cv`` refits on that many folds.
        """
        n = len(K)
        if self.cv is None:  # only reached for threshold decoding
            own = self.alpha_ * (np.diag(K) + self.bias)
            scores = self._raw_scores(K, self.alpha_, codes, Kpsi, Y)
            return scores - (own[:, None] * codes) @ self.output_matrix_
        oof = np.full(Y.shape, np.nan)
        if n < 2 * self.cv:
            return oof
        folds = np.random.default_rng(self.random_state).permutation(n) % self.cv
        for fold in range(self.cv):
            train, test = folds != fold, folds == fold
            sub_psi = Kpsi[np.ix_(train, train)]
            sol = self._solve(K[np.ix_(train, train)], sub_psi, self.alpha_[train])
            oof[test] = self._raw_scores(K[np.ix_(test, train)], sol.alpha, codes[train], sub_psi, Y[train])
        return oof

    def _fit_hinge_decoding(self, K: np.ndarray, Kpsi: np.ndarray, codes: np.ndarray, Y: np.ndarray) -> None:
        """Choose per-label thresholds and the probability calibration.

        Label transfer outputs a weighted label frequency of the nearest
        training samples, already a probability: its threshold is 0.5 (the
        weighted majority) and, unless ``cv`` asks for refitted folds, it is
        used as ``predict_proba`` directly. Threshold decoding picks each
        label's F1-optimal threshold and Platt scaling on held-out scores.
        """
        T = Y.shape[1]
        transfer = self._transfer_decoding
        self.thresholds_ = np.full(T, 0.5 if transfer else 0.0)
        if transfer and self.cv is None:
            self.platt_ = None
            return
        oof = self._held_out_scores(K, Kpsi, codes, Y)
        usable = np.zeros(T, dtype=bool)
        for t in range(T):
            known = ~np.isnan(Y[:, t]) & np.isfinite(oof[:, t])
            if len(np.unique(Y[known, t])) == 2:
                usable[t] = True
                if not transfer:
                    self.thresholds_[t] = _best_f1_threshold(oof[known, t], Y[known, t])
        self.platt_ = _fit_platt(oof, Y, usable)

    def _hinge_scores(self, X) -> np.ndarray:
        Kx = self._kernel(X, self.X_fit_)
        # only the polynomial output kernel needs K_ψ itself; the linear ones use its factors
        Kpsi = self._output_kernel(self.codes_, self.codes_) if self.output_kernel == "polynomial" else None
        return self._raw_scores(Kx, self.alpha_, self.codes_, Kpsi, self.Y_fit_)

    # ------------------------------------------------------------------ predict
    def decision_function(self, X: Any) -> np.ndarray:
        """Per-label scores: label t is predicted where its score exceeds ``thresholds_[t]``.

        Parameters
        ----------
        X : {array-like, sparse matrix} of shape (n_samples, n_features)
            Inputs, or the kernel K(X, X_train) with ``kernel="precomputed"``.

        Returns
        -------
        scores : ndarray of shape (n_samples, n_labels)
            The regression outputs (squared loss; estimates of 2 P(y=1|x) − 1)
            or the decision values / label-transfer frequencies (hinge).
        """
        check_is_fitted(self, "thresholds_")
        X = validate_data(self, X, accept_sparse="csr", dtype=np.float64, reset=False)
        return self._squared_scores(X) if self.loss == "squared" else self._hinge_scores(X)

    def predict(self, X: Any) -> np.ndarray:
        """The labels of each row of X.

        Parameters
        ----------
        X : {array-like, sparse matrix} of shape (n_samples, n_features)
            Inputs, as for ``decision_function``.

        Returns
        -------
        labels : ndarray of shape (n_samples, n_labels) or (n_samples,)
            0/1 per label; for a 1-D ``y`` in fit, the class with the highest
            score.
        """
        scores = self.decision_function(X)
        if self.classes_ is not None:
            return self.classes_[np.argmax(scores - self.thresholds_, axis=1)]
        predicted = scores > self.thresholds_
        if self.at_least_one_:
            empty = np.flatnonzero(~predicted.any(axis=1))
            predicted[empty, np.argmax(scores[empty] - self.thresholds_, axis=1)] = True
        return predicted.astype(int)

    def predict_proba(self, X: Any) -> np.ndarray:
        """P(label t = 1 | x): Platt-scaled held-out scores, or the label-transfer frequency.

        Parameters
        ----------
        X : {array-like, sparse matrix} of shape (n_samples, n_features)
            Inputs, as for ``decision_function``.

        Returns
        -------
        proba : ndarray of shape (n_samples, n_labels)
            One probability per label; for a 1-D ``y`` in fit, per class,
            normalised to sum to one over the classes.
        """
        scores = self.decision_function(X)
        if self.platt_ is None:  # label transfer: a weighted label frequency already
            proba = np.clip(scores, 0.0, 1.0)
        else:
            a, b, usable = self.platt_
            proba = np.where(usable, expit(a * scores + b), self._prior)
        if self.classes_ is not None:
            total = proba.sum(axis=1, keepdims=True)
            proba = np.divide(proba, total, out=np.full_like(proba, 1.0 / proba.shape[1]), where=total > 0)
        return proba

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.sparse = True
        tags.input_tags.pairwise = self.kernel == "precomputed"
        tags.target_tags.required = True
        tags.target_tags.multi_output = True
        # Not a ClassifierMixin: a 2-D y is a label matrix whose NaN entries are unknown labels, which
        # scikit-learn's classifier checks (rightly, for a classifier) refuse. What it accepts is said here:
        # one class per sample (a 1-D y, any number of classes) or several 0/1 labels per sample.
        tags.classifier_tags = ClassifierTags(multi_class=True, multi_label=True)
        return tags


# ---------------------------------------------------------------- least squares in an eigenbasis
class _Basis:
    """The centred training inputs in the eigenbasis of their Gram matrix, for the leave-one-out path, and
    that Gram matrix itself, for the one exact solve at the chosen C.

    ``Z`` (float32) has ZᵀZ = diag(s): Z = Φ_c V for the primal form (fewer
    features than rows, V the eigenvectors of Φ_cᵀΦ_c / scale), Z = U S^½ for
    the dual one (K_c / scale = U S Uᵀ). The eigendecomposition is the cost
    of model selection, and it only ranks candidates and places thresholds,
    so it is computed in single precision (1.7–1.8× faster than double);
    ``gram`` (float64: Φ_cᵀΦ_c / scale, or K_c / scale) gives the
    coefficients of the chosen model exactly, by one Cholesky factorisation.
    """

    def __init__(self, Z, s, gram, scale, features=None, center=None, col_mean=None, total_mean=0.0):
        self.Z, self.s, self.gram, self.scale = Z, s, gram, scale
        self.features, self.center = features, center
        self.col_mean, self.total_mean = col_mean, total_mean

    @property
    def primal(self) -> bool:
        return self.features is not None


def _eigenbasis(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs of a symmetric PSD matrix in single precision, without the directions at rounding level."""
    # scipy's LAPACK build: 12.7 ms against numpy's 17.7 ms for the same syevd at 333 × 333 (CPU time, 1 thread)
    s, V = scipy.linalg.eigh(M.astype(np.float32), driver="evd", overwrite_a=True, check_finite=False)
    keep = s > SINGLE_RANK_TOL * max(float(s.max(initial=0.0)), 1e-30)
    return s[keep].astype(np.float64), V[:, keep]


def _primal_basis(features) -> _Basis:
    n = features.shape[0]
    features = _densified(features)
    mu = np.asarray(features.mean(axis=0)).ravel()
    G = _gram(features.T, features.T) - n * np.outer(mu, mu)  # centred Φᵀ Φ without densifying a sparse Φ
    scale = max(np.trace(G) / n, 1e-12)  # mean squared distance to the centroid → unit mean diagonal
    G /= scale
    s, V = _eigenbasis(G)
    V /= np.float32(np.sqrt(scale))
    Z = features @ V - (mu @ V).astype(np.float32)
    return _Basis(np.asarray(Z, dtype=np.float32), s, G, scale, features=features, center=mu)


def _dual_basis(K: np.ndarray) -> _Basis:
    col_mean = K.mean(axis=0)
    total = K.mean()
    Kc = K - col_mean[None, :] - col_mean[:, None] + total
    scale = max(np.trace(Kc) / len(K), 1e-12)
    Kc /= scale
    s, U = _eigenbasis(Kc)
    return _Basis(U * np.sqrt(s).astype(np.float32), s, Kc, scale, col_mean=col_mean, total_mean=total)


class _RidgeFit:
    """Label offsets and leave-one-out predictions on the scored rows of one ridge λ."""

    def __init__(self, offsets: np.ndarray, loo: np.ndarray) -> None:
        self.offsets, self.loo = offsets, loo


def _codes(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """±1 codes, 0 where unknown, and the mask of known entries."""
    known = ~np.isnan(Y)
    return np.where(known, 2.0 * np.nan_to_num(Y) - 1.0, 0.0), known


def _ridge_path(basis: _Basis, Y: np.ndarray, lams: list[float], scored: np.ndarray):
    """Multi-output ridge on ±1 codes with an unpenalised offset per label, for each ridge λ in turn.

    With Z centred, the fitted values are m + Z D Zᵀ (y − m) with D = (S + λ)⁻¹
    and the hat matrix H = 11ᵀ/n + Z D Zᵀ, so the exact leave-one-out
    prediction is y_i − (y_i − ŷ_i) / (1 − H_ii). Zᵀ(y − m) does not depend
    on λ and is computed once; with unknown labels it changes with the EM fill.
    """
    codes, known = _codes(Y)
    Z, n = basis.Z, len(basis.Z)
    Zs = Z[scored]
    Zs2 = (Zs * Zs).astype(np.float64)
    complete = bool(known.all())
    if complete:
        offsets = codes.mean(axis=0)
        projected = Z.T @ (codes - offsets).astype(np.float32)
    for lam in lams:
        D = 1.0 / (basis.s + lam)
        D32 = D.astype(np.float32)[:, None]
        if complete:
            fitted, filled = Zs @ (D32 * projected), codes
        else:
            smooth, offsets, filled = _em_fit(lambda R, D32=D32: Z @ (D32 * (Z.T @ R.astype(np.float32))), codes, known)
            fitted = smooth[scored]
        inflation = (1.0 / (1.0 - np.minimum(1.0 / n + Zs2 @ D, 1.0 - 1e-9))).astype(np.float32)
        target = filled[scored].astype(np.float32)
        residual = target - offsets.astype(np.float32) - fitted.astype(np.float32)
        loo = target - residual * inflation[:, None]
        if not complete:
            loo[~known[scored]] = np.nan
        yield _RidgeFit(offsets, loo)


def _scan_C(basis: _Basis, Y: np.ndarray, scored: np.ndarray, grid, shared: bool, truth, known):
    """Leave-one-out micro-F1 along the C grid, coarse to fine: every other C, then the two beside the best.

    The criterion rises to one peak along C and falls past it (ridge moves
    from every label at its mean to interpolating the training set; the
    curves of every MULAN set in docs/benchmarks.md are single-peaked), so
    the half-decade steps are needed only next to the best decade: 7 of 10
    evaluations. Returns {C: (F1, fit)} in increasing C.
    """
    Ys = Y[scored]
    tried: dict[int, tuple[float, _RidgeFit]] = {}

    def scan(indices) -> None:
        todo = [i for i in indices if 0 <= i < len(grid) and i not in tried]
        for i, fit in zip(todo, _ridge_path(basis, Y, [1.0 / grid[i] for i in todo], scored), strict=True):
            if shared:
                f1 = _best_shared_threshold(fit.loo, truth, known)[1]
            else:
                f1 = _micro_f1(fit.loo, Ys, _per_label_thresholds(fit.loo, Ys))
            tried[i] = (f1, fit)

    scan(range(0, len(grid), 2))
    top = max(sorted(tried), key=lambda i: tried[i][0])  # the first of equal scores: the smaller C
    scan((top - 1, top + 1))
    return {grid[i]: tried[i] for i in sorted(tried)}


def _exact_fit(basis: _Basis, Y: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients in input space and label offsets of the ridge at λ, in double precision.

    Primal: W = (G + λ)⁻¹ Φ_cᵀ (y − m) / scale, f(x) = m + (φ(x) − μ) W.
    Dual: A = (K_c / scale + λ)⁻¹ (y − m), f(x) = m + k_c(x) A / scale.
    One Cholesky factorisation serves every label and every EM step.
    """
    M = basis.gram
    try:
        factor = scipy.linalg.cho_factor(M + lam * np.eye(len(M)), check_finite=False)
    except np.linalg.LinAlgError:  # a λ at rounding level of the Gram matrix: the eigen-solve copes
        s, V = np.linalg.eigh(M)
        inverse = (V / np.maximum(s + lam, 1e-300)) @ V.T
        factor = None

    def solve(R: np.ndarray) -> np.ndarray:
        return scipy.linalg.cho_solve(factor, R, check_finite=False) if factor else inverse @ R

    if basis.primal:
        Phi, mu = basis.features, basis.center

        def coefficients(R: np.ndarray) -> np.ndarray:  # R is centred, so Φ_cᵀ R = Φᵀ R
            return solve(np.asarray(Phi.T @ R)) / basis.scale

        def fitted(W: np.ndarray) -> np.ndarray:
            return np.asarray(Phi @ W) - mu @ W
    else:

        def coefficients(R: np.ndarray) -> np.ndarray:
            return solve(R)

        def fitted(W: np.ndarray) -> np.ndarray:
            return M @ W

    codes, known = _codes(Y)
    if known.all():
        offsets = codes.mean(axis=0)
        return coefficients(codes - offsets), offsets
    _, offsets, filled = _em_fit(lambda R: fitted(coefficients(R)), codes, known)
    return coefficients(filled - offsets), offsets


def _em_fit(smoother, codes: np.ndarray, known: np.ndarray):
    """Least squares on the known codes only: fill the unknown with the fit and refit until the fill settles.

    ``smoother`` maps centred targets R to the fitted values of the ridge on
    them (Z D Zᵀ R in the eigenbasis, the exact solve otherwise). Each step
    minimises a majoriser of the masked loss (EM for a Gaussian model with
    missing responses), so the iteration converges to the fit on the known
    entries alone; started from the label means. Returns the last fitted
    values, the offsets and the filled codes.
    """
    counts = np.maximum(known.sum(axis=0), 1)
    filled = np.where(known, codes, codes.sum(axis=0) / counts)
    for _ in range(EM_MAX_ITER):
        offsets = filled.mean(axis=0)
        fitted = offsets + smoother(filled - offsets)
        change = np.abs(fitted - filled)[~known].max(initial=0.0)
        filled = np.where(known, codes, fitted)
        if change < EM_TOL:
            break
    offsets = filled.mean(axis=0)
    return smoother(filled - offsets), offsets, filled


# ---------------------------------------------------------------- thresholds and calibration
def _best_shared_threshold(
    scores: np.ndarray, truth: np.ndarray, known: np.ndarray | None = None, at_least_one: bool = False
) -> tuple[float, float]:
    """The one threshold for every label that maximises micro-F1 of ``scores > threshold``, and that F1.

    With ``at_least_one`` a sample left without a label gets its best one
    (entries not ``known`` count neither way; None: all are). Every candidate
    threshold is scored at once from the sorted scores. Only the highest
    scores need sorting: a threshold that predicts m entries has
    F1 = 2 tp / (m + P) ≤ 2P / (m + P), so once the best F1 among the top m
    beats that bound, no lower threshold can win (all are sorted otherwise).
    """
    if known is None:
        s_all, y_all = scores.ravel(), truth.ravel()
    else:
        known = known & np.isfinite(scores)
        s_all, y_all = scores[known], truth[known]
    N, P = len(s_all), int(y_all.sum())
    if N == 0:
        return 0.0, 0.0
    forced = _row_best(scores, truth, np.ones(truth.shape, bool) if known is None else known) if at_least_one else None
    top = 8 * P + 20 if 8 * P + 20 < N else N
    while True:
        take = np.argpartition(-s_all, top)[: top + 1] if top < N else np.arange(N)
        order = take[np.argsort(-s_all[take])]
        s, y = s_all[order].astype(np.float64), y_all[order]  # a float32 midpoint can round onto a score
        cuts = np.append((s[:-1] + s[1:]) / 2, s[-1] - 1.0)[:top]
        tp = np.cumsum(y)[:top]
        predicted = np.arange(1, top + 1)
        if forced is not None:
            sorted_best, forced_known, forced_true = forced
            # a cut c leaves the rows whose best score is ≤ c empty: each gets its best label
            empty = np.searchsorted(sorted_best, cuts, side="right")
            tp = tp + forced_true[empty]
            predicted = predicted + forced_known[empty]
        f1 = 2 * tp / (predicted + P)
        f1[:-1][s[1 : len(f1)] == s[: len(f1) - 1]] = -1.0  # a cut between tied scores splits nothing
        best = int(np.argmax(f1))
        if top == N or f1[best] >= 2 * P / (top + P):
            return float(cuts[best]), float(f1[best])
        top = N


def _row_best(scores: np.ndarray, truth: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each row's best score, sorted, and running counts of rows whose best label is known and true.

    A row is empty when even its best score is under the threshold; its
    forced label counts as a prediction only where that label is known.
    """
    masked = np.where(np.isfinite(scores), scores, -np.inf)
    best = masked.argmax(axis=1)
    rows = np.arange(len(scores))
    row_best = masked[rows, best].astype(np.float64)
    usable = np.isfinite(row_best)
    order = np.argsort(row_best[usable])
    counted = known[rows, best][usable][order]
    correct = truth[rows, best][usable][order]
    return row_best[usable][order], np.concatenate([[0], np.cumsum(counted)]), np.concatenate([[0], np.cumsum(correct)])


def _per_label_thresholds(scores: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Each label's F1-optimal threshold; +inf for a label never seen positive."""
    thresholds = np.full(Y.shape[1], np.inf)
    for t in range(Y.shape[1]):
        known = ~np.isnan(Y[:, t]) & np.isfinite(scores[:, t])
        if Y[known, t].sum() > 0:
            thresholds[t] = _best_f1_threshold(scores[known, t], Y[known, t])
    return thresholds


def _micro_f1(scores: np.ndarray, Y: np.ndarray, thresholds: np.ndarray) -> float:
    known = ~np.isnan(Y) & np.isfinite(scores)
    predicted = (scores > thresholds) & known
    truth = (np.nan_to_num(Y) > 0.5) & known
    return float(2 * (predicted & truth).sum() / max(predicted.sum() + truth.sum(), 1))


def _fit_platt(scores: np.ndarray, Y: np.ndarray, usable: np.ndarray, iterations: int = 25):
    """Per-label Platt scaling P(y=1 | s) = σ(a s + b), all usable labels at once by Newton's method.

    A light L2 penalty on a keeps separable labels finite. Entries with an
    unknown label or no held-out score are ignored; labels not ``usable``
    (never seen both ways) keep a = 1, b = 0 and are answered by the prior.
    """
    a = np.ones(Y.shape[1])
    b = np.zeros(Y.shape[1])
    cols = np.flatnonzero(usable)
    # one row per label (contiguous), and only the labels whose Newton step has not yet settled
    mask = (~np.isnan(Y[:, cols]) & np.isfinite(scores[:, cols])).T
    s = np.where(mask, scores[:, cols].T, 0.0)
    y = np.where(mask, Y[:, cols].T == 1, 0.0)
    w = None if mask.all() else mask.astype(np.float64)
    ac, bc = a[cols], b[cols]
    ridge = 1e-3
    active = np.arange(len(cols))
    for _ in range(iterations):
        if not len(active):
            break
        sa, ya = s[active], y[active]
        p = expit(ac[active, None] * sa + bc[active, None])
        h = p * (1 - p)
        r = p - ya
        if w is not None:
            h *= w[active]
            r *= w[active]
        hs = h * sa
        ga = np.einsum("ij,ij->i", r, sa) + ridge * ac[active]
        gb = r.sum(axis=1)
        haa, hab, hbb = np.einsum("ij,ij->i", hs, sa) + ridge, hs.sum(axis=1), h.sum(axis=1) + 1e-12
        det = haa * hbb - hab * hab
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        step_a = (hbb * ga - hab * gb) / det
        step_b = (haa * gb - hab * ga) / det
        ac[active] -= step_a
        bc[active] -= step_b
        active = active[np.maximum(np.abs(step_a), np.abs(step_b)) >= 1e-6]
    a[cols], b[cols] = ac, bc
    return a, b, usable


def _best_f1_threshold(scores: np.ndarray, labels: np.ndarray) -> float:
    """The threshold between sorted scores that maximises F1 of ``scores > threshold``."""
    order = np.argsort(-scores)
    s, y = scores[order], labels[order]
    tp = np.cumsum(y)
    fp = np.cumsum(1 - y)
    positives = y.sum()
    f1 = 2 * tp / (tp + fp + positives)
    best = int(np.argmax(f1))
    if best + 1 < len(s):
        return float((s[best] + s[best + 1]) / 2)
    return float(s[best] - 1e-9)
