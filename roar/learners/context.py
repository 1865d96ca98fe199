"""A step's effect in a tower from its pair and its context (issue 27), with calibrated confidence.

Pair trials release one object onto another on a bare table; in a tower the
same release lands on a stack, and rims, toppling and nesting change with
what lies below. :class:`ContextEffectClassifier` learns the effect of a
release onto a tower from a row of numbers the caller builds (the planner's
adapter, :mod:`roar.planning.context`): the pair's own effect as a one-hot
weighted by its confidence (so sparse context data still helps: where the
context changes nothing the pair effect is the answer), the same for the
pairs (support, top) and (support, released), the tower's height, and the
three objects' perception features.

It is a multinomial logistic regression on standardised inputs, with the
regularisation ``C`` chosen by stratified cross-validation on log-loss: a
proper scoring rule, so the confidence it gives is calibrated by
construction (it is the model that predicts held-out effects with the least
surprise), not a margin rescaled after the fact.

:class:`PairEffectBaseline` is the plain baseline it is tested against: the
pair's effect, with the pair's confidence, whatever the tower.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import log_loss
from sklearn.model_selection import StratifiedKFold
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils._param_validation import Interval
from sklearn.utils.multiclass import unique_labels
from sklearn.utils.validation import check_is_fitted, validate_data


class ContextEffectClassifier(ClassifierMixin, BaseEstimator):
    """Effect of a release onto a tower, from its pair effect and context features.

    Parameters
    ----------
    Cs : tuple of float, default=(0.01, 0.1, 1.0, 10.0)
        The inverse regularisation strengths tried; the one with the least cross-validated log-loss is kept.
    cv : int, default=3
        Folds of the stratified cross-validation (fewer when a category has fewer examples).

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The effects seen in ``fit``.
    C_ : float
        The strength chosen (the first of ``Cs`` when there is too little data to cross-validate).
    model_ : Pipeline or None
        Scaler and logistic regression; None when ``fit`` saw one effect only.
    n_features_in_ : int
        Columns of ``X``.

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.context import ContextEffectClassifier
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(60, 2))
    >>> y = np.where(X[:, 0] > 0, "piled-up", "tumbled-over")
    >>> model = ContextEffectClassifier().fit(X, y)
    >>> float((model.predict(X) == y).mean()) > 0.9
    True
    """

    _parameter_constraints: ClassVar[dict] = {
        "Cs": ["array-like"],
        "cv": [Interval(Integral, 2, None, closed="left")],
    }

    def __init__(self, *, Cs: tuple[float, ...] = (0.01, 0.1, 1.0, 10.0), cv: int = 3) -> None:
        self.Cs = Cs
        self.cv = cv

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any) -> ContextEffectClassifier:
        """Choose ``C`` by cross-validation and fit on all of ``X``, ``y``.

        Parameters
        ----------
        X : array-like of shape (n, d)
            One row per executed release (see the module docstring).
        y : array-like of shape (n,)
            The effect observed.

        Returns
        -------
        self : ContextEffectClassifier
        """
        X, y = validate_data(self, X, y)
        self.classes_ = unique_labels(y)
        if len(self.Cs) == 0 or any(not isinstance(c, Real) or c <= 0 for c in self.Cs):
            raise ValueError(f"Cs must be positive numbers, got {self.Cs!r}")
        if len(self.classes_) == 1:
            self.C_, self.model_ = float(self.Cs[0]), None
            return self
        self.C_ = self._choose(X, y)
        self.model_ = self._pipeline(self.C_).fit(X, y)
        return self

    def _pipeline(self, C: float) -> Pipeline:
        return make_pipeline(StandardScaler(), LogisticRegression(C=C, max_iter=2000))

    def _choose(self, X: np.ndarray, y: np.ndarray) -> float:
        """The ``C`` of least held-out log-loss; the first when a category has too few rows to cross-validate."""
        folds = min(self.cv, int(min(np.sum(y == c) for c in self.classes_)))
        if folds < 2:
            return float(self.Cs[0])
        splits = list(StratifiedKFold(folds, shuffle=True, random_state=0).split(X, y))
        losses = []
        for C in self.Cs:
            loss = 0.0
            for train, test in splits:
                model = self._pipeline(float(C)).fit(X[train], y[train])
                proba = _aligned(model.predict_proba(X[test]), model.classes_, self.classes_)
                loss += log_loss(y[test], proba, labels=self.classes_)
            losses.append(loss)
        return float(self.Cs[int(np.argmin(losses))])

    def predict_proba(self, X: Any) -> np.ndarray:
        """Probability of each effect of ``classes_``, per row.

        Parameters
        ----------
        X : array-like of shape (n, d)

        Returns
        -------
        proba : ndarray of shape (n, k)
        """
        check_is_fitted(self)
        X = validate_data(self, X, reset=False)
        if self.model_ is None:
            return np.ones((X.shape[0], 1))
        return _aligned(self.model_.predict_proba(X), self.model_.classes_, self.classes_)

    def predict(self, X: Any) -> np.ndarray:
        """The most probable effect per row.

        Parameters
        ----------
        X : array-like of shape (n, d)

        Returns
        -------
        y : ndarray of shape (n,)
        """
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


class PairEffectBaseline(ClassifierMixin, BaseEstimator):
    """The pair's effect, whatever the tower: the plain baseline a context learner must beat.

    Parameters
    ----------
    floor : float, default=0.01
        Probability left to every other effect (a pair effect is not certain), shared out evenly.

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The effects: the columns of ``X``'s one-hot pair effect.
    n_features_in_ : int
        Columns of ``X``.

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.context import PairEffectBaseline
    >>> X = np.array([[1.0, 0.0], [0.0, 0.8]])
    >>> PairEffectBaseline(effects=("a", "b")).fit(X, ["a", "b"]).predict(X).tolist()
    ['a', 'b']
    """

    _parameter_constraints: ClassVar[dict] = {
        "effects": ["array-like"],
        "floor": [Interval(Real, 0, 1, closed="left")],
    }

    def __init__(self, *, effects: tuple[str, ...] = (), floor: float = 0.01) -> None:
        self.effects = effects
        self.floor = floor

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any) -> PairEffectBaseline:
        """Nothing to learn: the first ``len(effects)`` columns of ``X`` are the pair effect's one-hot.

        Parameters
        ----------
        X : array-like of shape (n, d)
        y : array-like of shape (n,)

        Returns
        -------
        self : PairEffectBaseline
        """
        X, y = validate_data(self, X, y)
        if not self.effects or X.shape[1] < len(self.effects):
            raise ValueError(f"X needs a one-hot column per effect first ({len(self.effects)} effects)")
        self.classes_ = np.asarray(self.effects)
        return self

    def predict_proba(self, X: Any) -> np.ndarray:
        """The pair effect's confidence on its effect, the rest spread evenly.

        Parameters
        ----------
        X : array-like of shape (n, d)

        Returns
        -------
        proba : ndarray of shape (n, k)
        """
        check_is_fitted(self)
        X = validate_data(self, X, reset=False)
        hot = np.clip(X[:, : len(self.classes_)], 0.0, 1.0)
        known = hot.max(axis=1, keepdims=True)
        k = len(self.classes_)
        proba = np.where(hot == known, known, 0.0) * (known > 0) + (1 - known) / k
        proba = np.maximum(proba, self.floor / k)
        return proba / proba.sum(axis=1, keepdims=True)

    def predict(self, X: Any) -> np.ndarray:
        """The pair effect per row.

        Parameters
        ----------
        X : array-like of shape (n, d)

        Returns
        -------
        y : ndarray of shape (n,)
        """
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def _aligned(proba: np.ndarray, have: np.ndarray, want: np.ndarray) -> np.ndarray:
    """``proba``'s columns (``have``) laid out as ``want``: a fold that missed a category gives it 0."""
    out = np.zeros((proba.shape[0], len(want)))
    for j, c in enumerate(have):
        out[:, int(np.searchsorted(want, c))] = proba[:, j]
    return out
