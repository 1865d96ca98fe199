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

It is gradient-boosted trees with the log-loss objective (the context
changes an effect through interactions: a pile on a tall tower of narrow
objects tumbles, which no linear model of the inputs says), its leaf size
(how much data a rule needs) chosen by stratified cross-validation on
log-loss (a proper scoring rule); shallow, slowly learning trees keep the
noise of tower outcomes out, and under-state their confidence for it, so a
sigmoid per effect fitted out of fold (``CalibratedClassifierCV``) makes the
confidence say how often the effect is right.

:class:`PairEffectBaseline` is the plain baseline it is tested against: the
pair's effect, with the pair's confidence, whatever the tower.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.calibration import CalibratedClassifierCV
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.metrics import log_loss
from sklearn.model_selection import StratifiedKFold
from sklearn.utils._param_validation import Interval
from sklearn.utils.multiclass import unique_labels
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits


class ContextEffectClassifier(ClassifierMixin, BaseEstimator):
    """Effect of a release onto a tower, from its pair effect and context features.

    Parameters
    ----------
    leaves : tuple of int, default=(3, 10, 40, 80)
        The least rows per leaf tried; the one with the least cross-validated log-loss is kept.
    cv : int, default=3
        Folds of the stratified cross-validation (fewer when a category has fewer examples).

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The effects seen in ``fit``.
    leaf_ : int
        The leaf size chosen (the largest of ``leaves`` when there is too little data to cross-validate).
    calibrated_ : bool
        Whether the confidence is calibrated (a sigmoid fitted out of fold): False when ``fit`` saw one effect
        only, or too few rows of some effect for two folds.
    model_ : CalibratedClassifierCV or HistGradientBoostingClassifier or None
        The trees with a sigmoid calibration fitted out of fold; the trees alone when a category has too few rows
        to calibrate; None when ``fit`` saw one effect only.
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
        "leaves": ["array-like"],
        "cv": [Interval(Integral, 2, None, closed="left")],
    }

    def __init__(self, *, leaves: tuple[int, ...] = (3, 10, 40, 80), cv: int = 3) -> None:
        self.leaves = leaves
        self.cv = cv

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any) -> ContextEffectClassifier:
        """Choose the leaf size by cross-validation and fit on all of ``X``, ``y``.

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
        if len(self.leaves) == 0 or any(not isinstance(k, Integral) or k < 1 for k in self.leaves):
            raise ValueError(f"leaves must be positive integers, got {self.leaves!r}")
        if len(self.classes_) == 1:
            self.leaf_, self.model_, self.calibrated_ = int(max(self.leaves)), None, False
            return self
        # a few hundred releases fit in milliseconds on one thread; OpenMP's threads on a shared machine take seconds
        with threadpool_limits(1, user_api="openmp"):
            self.leaf_ = self._choose(X, y)
            folds = min(self.cv, int(min(np.sum(y == c) for c in self.classes_)))
            self.calibrated_ = folds >= 2
            if folds < 2:
                self.model_ = self._model(self.leaf_).fit(X, y)
            else:  # shallow slow trees under-state their confidence: a sigmoid per effect, fitted out of fold, fixes it
                self.model_ = CalibratedClassifierCV(self._model(self.leaf_), method="sigmoid", cv=folds).fit(X, y)
        return self

    def _model(self, leaf: int) -> HistGradientBoostingClassifier:
        # shallow, slow-learning trees: a tower's outcomes are noisy, and a deep fit learns the noise
        return HistGradientBoostingClassifier(max_iter=100, learning_rate=0.05, max_depth=3, min_samples_leaf=leaf,
                                              early_stopping=False, random_state=0)  # fmt: skip

    def _choose(self, X: np.ndarray, y: np.ndarray) -> int:
        """The leaf size of least held-out log-loss; the largest when a category has too few rows to cross-validate."""
        folds = min(self.cv, int(min(np.sum(y == c) for c in self.classes_)))
        if folds < 2:
            return int(max(self.leaves))
        splits = list(StratifiedKFold(folds, shuffle=True, random_state=0).split(X, y))
        losses = []
        for leaf in self.leaves:
            loss = 0.0
            for train, test in splits:
                model = self._model(int(leaf)).fit(X[train], y[train])
                proba = _aligned(model.predict_proba(X[test]), model.classes_, self.classes_)
                loss += log_loss(y[test], proba, labels=self.classes_)
            losses.append(loss)
        return int(self.leaves[int(np.argmin(losses))])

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
        with threadpool_limits(1, user_api="openmp"):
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
        check_is_fitted(self)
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
        check_is_fitted(self)
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def _aligned(proba: np.ndarray, have: np.ndarray, want: np.ndarray) -> np.ndarray:
    """``proba``'s columns (``have``) laid out as ``want``: a fold that missed a category gives it 0."""
    out = np.zeros((proba.shape[0], len(want)))
    for j, c in enumerate(have):
        out[:, int(np.searchsorted(want, c))] = proba[:, j]
    return out
