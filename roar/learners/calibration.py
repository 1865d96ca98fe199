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
