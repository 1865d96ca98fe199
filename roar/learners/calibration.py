"""Calibration: a learner's probabilities turned into confidences that match accuracy, at every table size.

Confidence is a promise: among the cells ROAR predicts with confidence p, a
fraction p is right. The learners rank categories well, but their
probabilities are not that promise -- a margin method's softmax is arbitrary
in scale, a ridge-smoothed factorisation is flat on a small table, and cross-
validation on cells that all agree cannot see how rare that value is.

:class:`Calibrator` is the one place where that is repaired. It is fitted on
out-of-fold predictions (cells no fitted model saw) and maps a prediction's
top probability p to the probability that the prediction is right:

    q = σ(a_s · logit(p) + b_s)                (Platt scaling, per stratum s)

followed, when at least :data:`ISOTONIC_MIN_CELLS` cells back it, by an
isotonic map of q (Niculescu-Mizil & Caruana 2005: with fewer cells isotonic
regression overfits). A *stratum* is the evidence behind a cell (the worker
defines them: an ordinary cell, a cell of a column whose training cells all
agree, a cell of an entity with no observation); each stratum's (a_s, b_s)
is shrunk toward the table's pooled (a, b):

    minimise  Σ_i∈s NLL(q_i, right_i) + λ/2 ‖(a_s, b_s) − (a, b)‖²

so a stratum of three cells borrows nearly everything from the pool, one of
three thousand nearly nothing. The pool itself is shrunk toward (0, logit of
the held-out accuracy): no trust in the scores, the same confidence for every
cell -- the honest answer of a table too small to say more. λ is chosen by cross-validation over the
held-out cells themselves (a grid; ties go to the larger λ). The bias b is
what lets a small table whose flat scores are right 90 % of the time say
0.9: a temperature alone cannot lift a flat five-category distribution's top
above 0.2.

For more than two categories the rest of the probability, 1 − q, is spread
over the other categories as the learner ranks them, mixed with the table's
category frequencies (weight η, fitted on the cells the learner got wrong):
a category a fold never saw is not given probability 10⁻⁹.

What the SQL views evaluate (the served cells of roar.affordance) is
:meth:`Calibrator.export`: per stratum (a, b) and the isotonic knots;
``roar.calibrate_top`` in the database is the same function, and a test
checks that both agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import expit, log_softmax, softmax

ISOTONIC_MIN_CELLS = 1000  # fewer held-out cells: isotonic regression overfits (Niculescu-Mizil & Caruana 2005)
SHRINKAGE_GRID = (0.3, 1.0, 3.0, 10.0, 30.0, 100.0)  # λ in pseudo-cells, chosen by cross-validation
DEFAULT_SHRINKAGE = 10.0  # too few cells to cross-validate λ: the middle of the grid
CV_MIN_CELLS = 200  # fewer held-out cells: λ is not cross-validated (five folds of fewer cells choose noise)
EPS = 1e-6
LOGIT_CAP = float(np.log((1 - EPS) / EPS))  # |logit(top)| beyond this is the same certainty (SQL caps it too)


def softmax_rows(scores: np.ndarray, temperature: float) -> np.ndarray:
    return softmax(scores / temperature, axis=1)


def fit_temperature(scores: np.ndarray, labels: np.ndarray) -> float:
    """The T in [e^-6, e^6] minimising the NLL of ``labels`` (column indices) under softmax(scores / T).

    The learners' own optional calibration (``calibrate=True``); the worker uses :class:`Calibrator`.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError("scores must be (n, k) with one label per row")

    def nll(log_t: float) -> float:
        return float(-log_softmax(scores / np.exp(log_t), axis=1)[np.arange(len(labels)), labels].mean())

    result = minimize_scalar(nll, bounds=(-6.0, 6.0), method="bounded", options={"xatol": 1e-3})
    return float(np.exp(result.x))


# ------------------------------------------------------------------ reliability
def reliability_bins(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> list[list[float]]:
    """Equal-width bins of confidence: [lower edge, cells, mean confidence, accuracy] per non-empty bin.

    What a reliability diagram draws; compact enough to keep in a run's metrics.
    """
    confidence = np.asarray(confidence, dtype=np.float64)
    correct = np.asarray(correct, dtype=np.float64)
    which = np.minimum((confidence * bins).astype(np.int64), bins - 1)
    out = []
    for b in range(bins):
        mask = which == b
        if mask.any():
            out.append([b / bins, int(mask.sum()), round(float(confidence[mask].mean()), 4),
                        round(float(correct[mask].mean()), 4)])  # fmt: skip
    return out


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> float:
    """Σ_b (n_b / n) |accuracy_b − mean confidence_b| over equal-width confidence bins."""
    n = len(confidence)
    if n == 0:
        return 0.0
    bins_ = reliability_bins(confidence, correct, bins)
    return float(sum(cells / n * abs(acc - conf) for _, cells, conf, acc in bins_))


def calibration_report(confidence: np.ndarray, correct: np.ndarray, bins: int = 10, seed: int = 0) -> dict:
    """ECE with what it rests on: its bins, the held-out cells, and the ECE a *perfectly* calibrated predictor
    would show on so few cells (its noise floor, by simulation: right ~ Bernoulli(confidence)).

    An ECE is judged against its floor: on 30 cells a perfect predictor's ECE is about 0.1, so a table that
    small cannot show calibration to 0.05 -- ``judgeable`` says whether the cells can.
    """
    confidence = np.asarray(confidence, dtype=np.float64)
    correct = np.asarray(correct, dtype=bool)
    n = len(confidence)
    if n == 0:
        return {"ece": None, "bins": bins, "cells": 0, "noise_floor": None, "judgeable": False}
    rng = np.random.default_rng(seed)
    draws = rng.random((200, n)) < confidence
    floor = float(np.mean([expected_calibration_error(confidence, d, bins) for d in draws]))
    ece = expected_calibration_error(confidence, correct, bins)
    return {"ece": round(ece, 4), "bins": bins, "cells": n, "noise_floor": round(floor, 4),
            "judgeable": floor <= 0.05}  # fmt: skip


# ------------------------------------------------------------------ the calibrator
def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), EPS, 1 - EPS)
    return np.log(p) - np.log1p(-p)


def _platt(design: np.ndarray, right: np.ndarray, centre: np.ndarray, shrinkage: float) -> np.ndarray:
    """MAP θ of P(right) = σ(design · θ) under a Gaussian prior N(centre, 1/shrinkage) per parameter.

    The objective is convex (a logistic likelihood plus a quadratic), so Newton's method with a halving
    step converges in a handful of small solves: thousands of these fits per selection cost milliseconds.
    """
    if len(design) == 0:
        return centre.copy()
    y = right.astype(np.float64)

    def objective(theta: np.ndarray) -> float:
        z = design @ theta
        penalty = theta - centre
        return float(np.sum(np.logaddexp(0.0, z) - y * z) + 0.5 * shrinkage * penalty @ penalty)

    theta, value = centre.astype(np.float64).copy(), objective(centre)
    eye = np.eye(len(centre))
    for _ in range(50):
        p = expit(design @ theta)
        grad = design.T @ (p - y) + shrinkage * (theta - centre)
        hessian = (design * (p * (1 - p))[:, None]).T @ design + shrinkage * eye
        step = np.linalg.solve(hessian, grad)
        t = 1.0
        while t > 1e-6:
            candidate = theta - t * step
            new = objective(candidate)
            if new <= value:
                break
            t /= 2
        if t <= 1e-6:
            break
        theta, moved, value = candidate, np.abs(t * step).max(), new
        if moved < 1e-8:
            break
    return theta


def _design(x: np.ndarray, covariates: np.ndarray | None) -> np.ndarray:
    """[logit(top), 1, covariates...] per cell."""
    parts = [np.asarray(x, dtype=np.float64)[:, None], np.ones((len(x), 1))]
    if covariates is not None:
        parts.append(np.asarray(covariates, dtype=np.float64).reshape(len(x), -1))
    return np.hstack(parts)


@dataclass
class Calibrator:
    """Top-label calibration by stratum, shrunk toward the table's pool; fitted on out-of-fold predictions.

    Parameters
    ----------
    shrinkage : float or None, default=None
        λ, in pseudo-cells; None chooses it from :data:`SHRINKAGE_GRID` by
        5-fold cross-validation over the cells (with at least
        :data:`CV_MIN_CELLS` of them; :data:`DEFAULT_SHRINKAGE` otherwise).
    seed : int, default=0
        The folds of that cross-validation.

    Attributes
    ----------
    pooled_ : ndarray of shape (2,)
        (a, b) of all cells together.
    strata_ : dict of int to ndarray of shape (2,)
        (a, b) per stratum seen in fitting; an unseen stratum uses the pool.
    knots_ : tuple of two ndarrays or None
        The isotonic map of q, when enough cells back it.
    eta_ : float
        Weight of the category frequencies in the rest of the distribution.
    prior_ : ndarray of shape (k,) or None
        Those frequencies.
    cells_ : dict of int to int
        Cells per stratum in fitting.

    Examples
    --------
    >>> import numpy as np
    >>> proba = np.array([[0.4, 0.3, 0.3]] * 20)        # flat, but the first category is right 90 % of the time
    >>> labels = np.array([0] * 18 + [1, 2])
    >>> calibrator = Calibrator(shrinkage=1.0).fit(proba, labels)
    >>> round(float(calibrator.transform(proba)[0, 0]), 2)
    0.88
    """

    shrinkage: float | None = None
    seed: int = 0
    pooled_: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    strata_: dict[int, np.ndarray] = field(default_factory=dict)
    knots_: tuple[np.ndarray, np.ndarray] | None = None
    eta_: float = 0.0
    prior_: np.ndarray | None = None
    cells_: dict[int, int] = field(default_factory=dict)
    shrinkage_: float = DEFAULT_SHRINKAGE
    width_: int = 2  # parameters per stratum: a, b and one per covariate
    fixed_: set[int] = field(default_factory=set)  # strata given a confidence, not fitted (and not iso-mapped)

    # -------------------------------------------------------------- fitting
    def fit(self, proba: np.ndarray, labels: np.ndarray, strata: np.ndarray | None = None,
            prior: np.ndarray | None = None, covariates: np.ndarray | None = None,
            fixed: dict[int, float] | None = None) -> Calibrator:  # fmt: skip
        """Fit on held-out probabilities (n, k), their true category indices, each cell's stratum and covariates
        (numbers that say how much evidence stands behind the cell: they shift its confidence, in every stratum
        alike). ``fixed`` gives strata whose confidence held-out cells cannot judge a confidence of their own,
        estimated elsewhere: their cells fit nothing, and every prediction of theirs gets that confidence."""
        proba, labels = np.asarray(proba, dtype=np.float64), np.asarray(labels, dtype=np.int64)
        strata = np.zeros(len(labels), dtype=np.int64) if strata is None else np.asarray(strata, dtype=np.int64)
        top = proba.argmax(axis=1) if len(proba) else np.zeros(0, dtype=np.int64)
        right = top == labels
        x = _logit(proba[np.arange(len(proba)), top]) if len(proba) else np.zeros(0)
        self.fit_top(x, right, strata, covariates, fixed)
        k = proba.shape[1] if proba.ndim == 2 else 0
        self.prior_ = _frequencies(labels, k) if prior is None else np.asarray(prior, dtype=np.float64)
        self.eta_ = _fit_eta(proba, labels, top, self.prior_) if k > 2 else 0.0
        return self

    def fit_top(self, x: np.ndarray, right: np.ndarray, strata: np.ndarray,
                covariates: np.ndarray | None = None, fixed: dict[int, float] | None = None) -> Calibrator:  # fmt: skip
        """Fit on logit(top probability) and whether the prediction was right (wide tables give only that)."""
        design = _design(x, covariates)
        right, strata = np.asarray(right, dtype=bool), np.asarray(strata)
        self.width_ = design.shape[1]
        fixed = fixed or {}
        judged = ~np.isin(strata, list(fixed))
        design, right, strata = design[judged], right[judged], strata[judged]
        self.shrinkage_ = self.shrinkage if self.shrinkage is not None else _choose_shrinkage(design, right, strata,
                                                                                               self.seed)  # fmt: skip
        self._fit_params(design, right, strata, self.shrinkage_)
        self.fixed_ = set(fixed)
        for stratum, confidence in fixed.items():  # σ(0 · x + logit(q)) = q, whatever the learner says
            theta = np.zeros(self.width_)
            theta[1] = float(_logit(np.array([confidence]))[0])
            self.strata_[int(stratum)], self.cells_[int(stratum)] = theta, 0
        self.knots_ = None
        if len(design) >= ISOTONIC_MIN_CELLS:
            from sklearn.isotonic import IsotonicRegression

            q = self._platt_q(design, strata)
            iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip").fit(q, right)
            self.knots_ = (np.asarray(iso.X_thresholds_), np.asarray(iso.y_thresholds_))
        return self

    def _fit_params(self, design: np.ndarray, right: np.ndarray, strata: np.ndarray, shrinkage: float) -> None:
        # the pool's prior: no trust in the scores (a = 0), the held-out accuracy for every cell (b), no effect of
        # the covariates: what a table of a few cells can honestly say; with many cells the data outweigh it
        accuracy = (right.sum() + 1.0) / (len(right) + 2.0)
        centre = np.zeros(design.shape[1])
        centre[1] = np.log(accuracy) - np.log1p(-accuracy)
        self.pooled_ = _platt(design, right, centre, shrinkage)
        self.strata_, self.cells_ = {}, {}
        for s in np.unique(strata).tolist():
            mask = strata == s
            self.strata_[int(s)] = _platt(design[mask], right[mask], self.pooled_, shrinkage)
            self.cells_[int(s)] = int(mask.sum())

    # -------------------------------------------------------------- applying
    def _platt_q(self, design: np.ndarray, strata: np.ndarray) -> np.ndarray:
        params = np.array([self.params_for(int(s)) for s in strata.tolist()]).reshape(len(design), -1)
        return expit(np.sum(design * params, axis=1))

    def top(self, x: np.ndarray, strata: np.ndarray | None = None, covariates: np.ndarray | None = None,
            isotonic: bool = True) -> np.ndarray:  # fmt: skip
        """P(the prediction is right) from logit(top probability), per cell's stratum and covariates."""
        x = np.clip(np.asarray(x, dtype=np.float64), -LOGIT_CAP, LOGIT_CAP)
        strata = np.zeros(len(x), dtype=np.int64) if strata is None else np.asarray(strata)
        design = _design(x, covariates)
        if design.shape[1] != self.width_:  # fitted without covariates, or with others: those it was fitted on
            design = design[:, : self.width_] if design.shape[1] > self.width_ else np.hstack(
                [design, np.zeros((len(x), self.width_ - design.shape[1]))])  # fmt: skip
        q = self._platt_q(design, strata)
        if isotonic and self.knots_ is not None:
            mapped = ~np.isin(strata, list(self.fixed_))  # a fixed confidence is what it is, not re-mapped
            q[mapped] = np.interp(q[mapped], *self.knots_)
        return q

    def transform(self, proba: np.ndarray, strata: np.ndarray | None = None,
                  covariates: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """Calibrated distributions: q at the learner's top category, 1 − q spread over the others."""
        proba = np.asarray(proba, dtype=np.float64)
        if proba.ndim != 2 or proba.shape[1] < 2 or len(proba) == 0:
            return proba
        rows = np.arange(len(proba))
        top = proba.argmax(axis=1)
        q = self.top(_logit(proba[rows, top]), strata, covariates)
        rest = _rest_shares(proba, top, self.prior_, self.eta_)
        # the learner's category stays the most likely: q ≥ (1 − q) · the largest other share (binary: q ≥ ½).
        # A calibrator that finds the learner wrong more often than not in some fitted stratum says so with ½,
        # the least a coherent distribution over the same answer can say; it does not swap the answer.
        largest = rest.max(axis=1)
        floored = np.maximum(q, largest / (1.0 + largest) + 1e-6)  # strictly: a tie would let argmax pick another
        # a fixed stratum's confidence is about the value, not about the learner: below the floor it is the other
        # value that is likelier, and the answer changes
        fixed = np.isin(np.zeros(len(q)) if strata is None else np.asarray(strata), list(self.fixed_))
        q = np.where(fixed, q, floored)
        out = rest * (1.0 - q)[:, None]
        out[rows, top] = q
        return out

    def export(self) -> dict[str, Any]:
        """What the database evaluates (``roar.calibrate_top``), and what a run's metrics record."""
        knots = None if self.knots_ is None else [np.round(k, 6).tolist() for k in self.knots_]
        return {
            "method": "platt per stratum, shrunk to the pool" + (", then isotonic" if knots else ""),
            "parameters": ["logit(top)", "1", *(f"covariate {i + 1}" for i in range(self.width_ - 2))],
            "pooled": [round(float(v), 6) for v in self.pooled_],
            "strata": {str(s): [round(float(v), 6) for v in p] for s, p in sorted(self.strata_.items())},
            "cells": {str(s): n for s, n in sorted(self.cells_.items())},
            "shrinkage": self.shrinkage_,
            "eta": round(float(self.eta_), 6),
            "fixed": sorted(str(s) for s in self.fixed_),
            "isotonic_knots": knots,
        }

    def params_for(self, stratum: int) -> list[float]:
        """θ of a stratum: [a, b, covariate coefficients...]. A stratum no held-out cell was of keeps the learner's
        own probabilities (a = 1, b = 0): the pool's map was learnt on other evidence, and carrying it over made
        an unknown object's coin-flip prior 0.98 sure."""
        if stratum in self.strata_:
            return [float(v) for v in self.strata_[stratum]]
        return [1.0, 0.0, *([0.0] * (self.width_ - 2))]


def _frequencies(labels: np.ndarray, k: int) -> np.ndarray:
    counts = np.bincount(labels, minlength=k).astype(np.float64) + 1.0  # Laplace: no category at zero
    return counts / counts.sum()


def _rest_shares(proba: np.ndarray, top: np.ndarray, prior: np.ndarray | None, eta: float) -> np.ndarray:
    """Per row, the shares of the non-top categories (summing to one): the learner's, mixed with the prior."""
    rows = np.arange(len(proba))
    model = proba.copy()
    model[rows, top] = 0.0
    total = model.sum(axis=1, keepdims=True)
    k = proba.shape[1]
    uniform = np.full_like(model, 1.0 / max(k - 1, 1))
    uniform[rows, top] = 0.0
    model = np.divide(model, total, out=uniform.copy(), where=total > 0)
    if prior is None or eta <= 0:
        return model
    base = np.tile(prior, (len(proba), 1))
    base[rows, top] = 0.0
    base /= base.sum(axis=1, keepdims=True)
    return (1.0 - eta) * model + eta * base


def _fit_eta(proba: np.ndarray, labels: np.ndarray, top: np.ndarray, prior: np.ndarray) -> float:
    """η ∈ [10⁻³, 1] maximising the likelihood of the true category among the non-top ones, where wrong."""
    wrong = top != labels
    if not wrong.any():
        return 1e-3
    p, z, t = proba[wrong], labels[wrong], top[wrong]

    def nll(eta: float) -> float:
        shares = _rest_shares(p, t, prior, eta)
        return float(-np.log(np.clip(shares[np.arange(len(z)), z], 1e-12, 1.0)).sum())

    return float(minimize_scalar(nll, bounds=(1e-3, 1.0), method="bounded", options={"xatol": 1e-3}).x)


def _choose_shrinkage(design: np.ndarray, right: np.ndarray, strata: np.ndarray, seed: int) -> float:
    """λ by 5-fold cross-validation of the held-out cells' log likelihood; the larger λ on a tie."""
    if len(design) < CV_MIN_CELLS:
        return DEFAULT_SHRINKAGE
    folds = np.random.default_rng(seed).permutation(len(design)) % 5
    best, best_loss = DEFAULT_SHRINKAGE, np.inf
    for lam in SHRINKAGE_GRID:
        loss = 0.0
        for f in range(5):
            test = folds == f
            fitted = Calibrator(shrinkage=lam)
            fitted.width_ = design.shape[1]
            fitted._fit_params(design[~test], right[~test], strata[~test], lam)
            q = np.clip(fitted._platt_q(design[test], strata[test]), EPS, 1 - EPS)
            loss -= float(np.sum(np.where(right[test], np.log(q), np.log1p(-q))))
        if loss <= best_loss + 1e-9:  # ties (and near-ties) to the larger λ: the grid ascends
            best, best_loss = lam, min(loss, best_loss)
    return best


def identity() -> Calibrator:
    """The learner's own probabilities (a table too small to calibrate on anything)."""
    return Calibrator(shrinkage=DEFAULT_SHRINKAGE)


def top_of(proba: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(top probability, top index) per row."""
    top = proba.argmax(axis=1)
    return proba[np.arange(len(proba)), top], top


def mean_confidence_gap(confidence: Sequence[float] | np.ndarray, correct: Sequence[bool] | np.ndarray) -> float:
    """|mean confidence − accuracy|: the promise on average, the first thing a user checks."""
    return abs(float(np.mean(confidence)) - float(np.mean(correct))) if len(confidence) else 0.0
