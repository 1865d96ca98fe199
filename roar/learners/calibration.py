"""Temperature scaling: turn max-margin scores into calibrated probabilities.

A max-margin learner ranks categories well but its scores are not
probabilities. Temperature scaling (Guo et al., 2017) fits one number T on
held-out scores so that softmax(s / T) minimises the negative log-likelihood
of the held-out labels; it keeps the ranking (the predicted category) and only
sharpens or flattens the distribution, which is what "calibrated" means here:
among cells predicted with probability p, about a fraction p is right.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import log_softmax, softmax


def softmax_rows(scores: np.ndarray, temperature: float) -> np.ndarray:
    return softmax(scores / temperature, axis=1)


def fit_temperature(scores: np.ndarray, labels: np.ndarray) -> float:
    """The T in [e^-6, e^6] minimising the NLL of ``labels`` (column indices) under softmax(scores / T)."""
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if scores.ndim != 2 or len(scores) != len(labels) or len(labels) == 0:
        raise ValueError("scores must be (n, k) with one label per row")

    def nll(log_t: float) -> float:
        return float(-log_softmax(scores / np.exp(log_t), axis=1)[np.arange(len(labels)), labels].mean())

    result = minimize_scalar(nll, bounds=(-6.0, 6.0), method="bounded", options={"xatol": 1e-3})
    return float(np.exp(result.x))


ISOTONIC_MIN_CELLS = 1000  # fewer held-out cells: isotonic regression overfits (Niculescu-Mizil & Caruana 2005)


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


class ConfidenceMap:
    """Scores → calibrated probabilities: a temperature softmax, then (with enough cells) an isotonic map.

    The isotonic step maps the top probability p_max to the observed frequency
    of being right (a piecewise-linear table, ``knots``) and rescales the other
    categories to keep the row summing to one. Both steps are monotone in
    p_max, so the predicted category never changes, and both are what SQL can
    evaluate from stored numbers (a softmax; a lookup with interpolation).
    """

    def __init__(self, temperature: float = 1.0, knots: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.temperature = temperature
        self.knots = knots

    @classmethod
    def fit(cls, scores: np.ndarray, labels: np.ndarray) -> ConfidenceMap:
        from sklearn.isotonic import IsotonicRegression

        labels = np.asarray(labels, dtype=np.int64)
        temperature = fit_temperature(scores, labels)
        knots = None
        if len(labels) >= ISOTONIC_MIN_CELLS:
            proba = softmax_rows(scores, temperature)
            top = proba.max(axis=1)
            right = (proba.argmax(axis=1) == labels).astype(np.float64)
            iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip").fit(top, right)
            knots = (np.asarray(iso.X_thresholds_), np.asarray(iso.y_thresholds_))
        return cls(temperature, knots)

    def __call__(self, scores: np.ndarray) -> np.ndarray:
        proba = softmax_rows(scores, self.temperature)
        if self.knots is None or proba.shape[1] < 2:
            return proba
        top_index = proba.argmax(axis=1)
        rows = np.arange(len(proba))
        top = proba[rows, top_index]
        second = np.partition(proba, -2, axis=1)[:, -2]
        rest = 1.0 - top
        # the predicted category must stay the most likely: p_top' ≥ p_second (1 − p_top') / (1 − p_top)
        floor = np.divide(second, rest + second, out=np.full_like(top, 0.5), where=rest + second > 0)
        new_top = np.maximum(np.interp(top, *self.knots), floor + 1e-9)  # strictly: ties would flip argmax
        scale = np.divide(1.0 - new_top, rest, out=np.zeros_like(rest), where=rest > 0)
        out = proba * scale[:, None]
        out[rows, top_index] = new_top
        return out

    def as_dict(self) -> dict:
        knots = None if self.knots is None else [np.round(k, 4).tolist() for k in self.knots]
        return {"temperature": round(float(self.temperature), 5), "isotonic_knots": knots}
