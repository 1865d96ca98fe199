"""Joint SVM: all labels of a multi-label problem in one max-margin optimisation.

The primal (the papers' eq. 10–11, typos fixed) learns one linear operator W
from the input feature space to the output feature space,

    min ½‖W‖² + C Σ_i ξ_i   s.t.  ⟨ψ(y_i), W φ(x_i)⟩ ≥ 1 − ξ_i,  ξ_i ≥ 0,

one constraint per *sample* rather than per (sample, label). Its dual is the
shared max-margin core with Q = K_x ∘ K_ψ (eq. 12, with the ½ the print
drops): n variables however many labels there are, which is why training
costs about one binary SVM. Labels are coded ±1, an unknown label (NaN) as 0,
so it drops out of every inner product: it constrains nothing, exactly as if
the entry were removed.

Output kernels:

* ``linear`` — K_ψ(y, y') = yᵀy' / T: the plain joint SVM, which implicitly
  learns a linear output kernel (section 3 of the paper);
* ``odds_ratio`` — yᵀ Q y' / T with Q the label log-odds-ratio matrix (eq.
  20–23), smoothed and projected onto the PSD cone so that it is a kernel;
* ``polynomial`` — (yᵀy'/T + 1)^d.

Decoding: for the linear kernels the operator's output is separable per label,
f(x) = Q Σ_i α_i y_i K(x_i, x) (Q = I for ``linear``), and label t is on when
f_t exceeds a per-label threshold chosen on internal cross-validation folds;
with ``decoding="transfer"`` (and always for ``polynomial``) the neighbour
label transfer of eq. (15) averages the label vectors of the K training samples
with the largest weights w_j = Σ_i α_i K(x_i, x) K_ψ(y_i, y_j).
``predict_proba`` is Platt-scaled per label on the same folds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import expit
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from roar.learners.kernels import kernel_matrix
from roar.learners.mmr import HadamardKernel, solve_dual

ODDS_WEIGHTS = (0.0, 0.5, 1.0)
# samples the odds-ratio weight is chosen on: three probe fits must cost a fraction of the real one;
# 500 chose a worse weight on the 150-label benchmark (micro-F1 0.014 vs 0.061) for little time saved
PROBE_SIZE = 1000


def _check_X(X: Any, what: str = "X") -> np.ndarray:
    A = np.asarray(X, dtype=np.float64)
    if A.ndim != 2:
        raise ValueError(f"{what} must be a 2-D array, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{what} contains NaN or infinity")
    return A


def _check_Y(Y: Any, n: int) -> np.ndarray:
    B = np.asarray(Y, dtype=np.float64)
    if B.ndim == 1:
        B = B[:, None]
    if B.ndim != 2 or len(B) != n:
        raise ValueError(f"Y must be an (n, T) array with n = {n} rows, got shape {B.shape}")
    known = ~np.isnan(B)
    if not np.all(np.isin(B[known], (0.0, 1.0))):
        raise ValueError("Y must hold 0, 1 or NaN (unknown)")
    return B


class JointSVM(BaseEstimator):
    """Multi-label classification with one max-margin dual for all labels.

    Parameters
    ----------
    C : box bound of the dual.
    kernel : input kernel: "rbf", "linear", "polynomial" or "precomputed" (X is then K(X, X_train)).
    gamma, degree, coef0 : input kernel parameters (gamma=None: 1 / (d · var(X)), scikit-learn's "scale").
    output_kernel : "linear", "odds_ratio" or "polynomial".
    output_degree : degree of the polynomial output kernel.
    odds_weight : weight of the (max-normalised) log odds ratios next to the identity
        in the odds-ratio kernel's Q (0 is the plain joint SVM), or "auto": chosen
        from 0, 0.5 and 1 by leave-one-out label transfer.
    center_outputs : centre each label's ±1 code by its training mean, so rare and frequent
        labels weigh alike in the output kernel.
    bias : constant added to the input kernel (a regularised bias).
    decoding : "threshold" (per-label thresholds) or "transfer" (eq. 15 neighbour label transfer).
    n_neighbors : K of eq. (15).
    cv : None (default): choose thresholds and calibrate ``predict_proba`` on
        leave-one-out decision values (the standard SVM approximation, free);
        an integer: on that many refitted folds.
    """

    def __init__(
        self,
        C: float = 1.0,
        kernel: str = "rbf",
        gamma: float | None = None,
        degree: int = 2,
        coef0: float = 1.0,
        output_kernel: str = "odds_ratio",
        output_degree: int = 2,
        odds_weight: float | str = "auto",
        center_outputs: bool = True,
        bias: float = 1.0,
        decoding: str = "transfer",
        n_neighbors: int = 10,
        cv: int | None = None,
        tol: float = 1e-2,
        max_sweeps: int = 500,
        random_state: int | None = None,
    ) -> None:
        self.C = C
        self.kernel = kernel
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
    def fit(self, X: Any, Y: Any) -> JointSVM:
        """Learn from inputs X (n, d) — or a precomputed (n, n) kernel — and labels Y (n, T) of 0/1/NaN."""
        self._check_params()
        X = _check_X(X)
        if len(X) == 0:
            raise ValueError("cannot fit on zero samples")
        Y = _check_Y(Y, len(X))
        if self.kernel == "precomputed" and X.shape[0] != X.shape[1]:
            raise ValueError("a precomputed kernel must be square (n, n) at fit time")
        self.n_features_in_ = X.shape[1]
        self.n_labels_ = Y.shape[1]
        self.X_fit_ = X
        self.gamma_ = self._gamma(X)
        K = self._input_kernel(X, X)
        self.Y_fit_ = Y
        codes, self.label_means_ = self._codes(Y)
        self.odds_weight_ = self._choose_odds_weight(K, codes, Y)
        self.output_matrix_ = self._output_matrix(Y, self.odds_weight_)
        Kpsi = self._output_kernel(codes, codes)
        solution = self._solve(K, Kpsi)
        self.alpha_, self.solution_, self.codes_ = solution.alpha, solution, codes
        self.n_sweeps_ = solution.sweeps
        self._fit_decoding(K, Kpsi, codes, Y)
        return self

    def _check_params(self) -> None:
        if not self.C > 0:
            raise ValueError("C must be positive")
        if self.kernel not in ("rbf", "linear", "polynomial", "precomputed"):
            raise ValueError("kernel must be 'rbf', 'linear', 'polynomial' or 'precomputed'")
        if self.output_kernel not in ("linear", "odds_ratio", "polynomial"):
            raise ValueError("output_kernel must be 'linear', 'odds_ratio' or 'polynomial'")
        if self.decoding not in ("threshold", "transfer"):
            raise ValueError("decoding must be 'threshold' or 'transfer'")
        if self.bias < 0:
            raise ValueError("bias must be non-negative")

    def _gamma(self, X: np.ndarray) -> float | None:
        if self.kernel != "rbf":
            return self.gamma
        if self.gamma is not None:
            return float(self.gamma)
        var = X.var()
        return 1.0 / (X.shape[1] * var) if var > 0 else 1.0

    def _input_kernel(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        if self.kernel == "precomputed":
            return A
        return kernel_matrix(A, B, kind=self.kernel, gamma=self.gamma_, degree=self.degree, coef0=self.coef0)  # type: ignore[arg-type]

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
            C=self.C,
            alpha0=alpha0,
            tol=self.tol,
            max_sweeps=self.max_sweeps,
            random_state=0 if self.random_state is None else int(self.random_state),
        )

    def _raw_scores(self, Kx: np.ndarray, alpha: np.ndarray, codes: np.ndarray, Kpsi_train: np.ndarray, Y: np.ndarray):
        """Per-label decision values for inputs with kernel rows Kx (m, n_train)."""
        if self.decoding == "transfer" or self.output_kernel == "polynomial":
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

    def _fit_decoding(self, K: np.ndarray, Kpsi: np.ndarray, codes: np.ndarray, Y: np.ndarray) -> None:
        """Choose per-label thresholds and the probability calibration.

        Label transfer outputs a weighted label frequency of the nearest
        training samples, already a probability: its threshold is 0.5 (the
        weighted majority) and, unless ``cv`` asks for refitted folds, it is
        used as ``predict_proba`` directly. Threshold decoding picks each
        label's F1-optimal threshold and Platt scaling on held-out scores.
        """
        T = Y.shape[1]
        transfer = self.decoding == "transfer" or self.output_kernel == "polynomial"
        self.thresholds_ = np.full(T, 0.5 if transfer else 0.0)
        self._prior = np.nan_to_num(np.nanmean(Y, axis=0), nan=0.5)  # labels never seen both ways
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

    # ------------------------------------------------------------------ predict
    def decision_function(self, X: Any) -> np.ndarray:
        check_is_fitted(self, "alpha_")
        X = _check_X(X)
        expected = self.X_fit_.shape[0] if self.kernel == "precomputed" else self.n_features_in_
        if X.shape[1] != expected:
            raise ValueError(f"X has {X.shape[1]} columns, expected {expected}")
        Kx = self._input_kernel(X, self.X_fit_)
        # only the polynomial output kernel needs K_ψ itself; the linear ones use its factors
        Kpsi = self._output_kernel(self.codes_, self.codes_) if self.output_kernel == "polynomial" else None
        return self._raw_scores(Kx, self.alpha_, self.codes_, Kpsi, self.Y_fit_)

    def predict(self, X: Any) -> np.ndarray:
        return (self.decision_function(X) > self.thresholds_).astype(int)

    def predict_proba(self, X: Any) -> np.ndarray:
        scores = self.decision_function(X)
        if self.platt_ is None:  # label transfer: a weighted label frequency already
            return np.clip(scores, 0.0, 1.0)
        a, b, usable = self.platt_
        proba = expit(a * scores + b)
        return np.where(usable, proba, self._prior)


def _fit_platt(scores: np.ndarray, Y: np.ndarray, usable: np.ndarray, iterations: int = 25):
    """Per-label Platt scaling P(y=1 | s) = σ(a s + b), all labels at once by Newton's method.

    A light L2 penalty on a keeps separable labels finite. Entries with an
    unknown label or no held-out score are ignored.
    """
    mask = ~np.isnan(Y) & np.isfinite(scores) & usable[None, :]
    s = np.where(mask, scores, 0.0)
    y = np.where(mask, np.nan_to_num(Y), 0.0)
    w = mask.astype(np.float64)
    a = np.ones(Y.shape[1])
    b = np.zeros(Y.shape[1])
    ridge = 1e-3
    for _ in range(iterations):
        p = expit(a * s + b)
        r = w * (p - y)
        h = w * p * (1 - p)
        ga, gb = (r * s).sum(0) + ridge * a, r.sum(0)
        haa, hab, hbb = (h * s * s).sum(0) + ridge, (h * s).sum(0), h.sum(0) + 1e-12
        det = haa * hbb - hab * hab
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        step_a = (hbb * ga - hab * gb) / det
        step_b = (haa * gb - hab * ga) / det
        a -= step_a
        b -= step_b
        if max(np.abs(step_a).max(initial=0.0), np.abs(step_b).max(initial=0.0)) < 1e-6:
            break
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
