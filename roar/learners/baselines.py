"""The plain learners every relation learner must beat, with the same fit(pairs, y, features) interface.

* ``PairFeatureSVC``: what a user would write with scikit-learn — an RBF SVC on
  the concatenated side features of the two entities, standardised.
* ``MarginalFrequency``: the per-row / per-column majority, smoothed: a cell's
  category distribution is its row's and its column's observed counts plus a
  prior pseudo-count, so an entity never seen falls back on the other side,
  and both unseen on the category frequencies.

Both answer every pair (an entity without features sits at the feature mean)
and return log-probability-like scores from ``decision_function`` for the
model selection's calibration.
"""

from __future__ import annotations

from numbers import Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from roar.learners.calibration import softmax_rows
from roar.learners.pairs import FeatureMap, Space, check_features, check_labels, check_pairs


class PairFeatureSVC(ClassifierMixin, BaseEstimator):
    """RBF SVC on [features(row entity), features(column entity)].

    Parameters
    ----------
    C : float, default=10.0
        The SVC's box bound (the benchmark's baseline setting).
    gamma : {"scale", "auto"} or float, default="scale"
        The RBF width, as scikit-learn's SVC takes it.

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The categories seen in ``fit``.
    scaler_ : StandardScaler
        Standardises the concatenated features.
    svc_ : SVC or None
        None when the training cells hold one category only.
    n_features_in_ : int
        Always 2: a pair (row entity, column entity).

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.baselines import PairFeatureSVC
    >>> size = {i: np.array([float(i % 2)]) for i in range(10)}  # small and large objects
    >>> pairs = np.array([(a, b) for a in range(10) for b in range(10) if a != b])
    >>> fits = np.where(pairs[:, 0] % 2 >= pairs[:, 1] % 2, "fits", "falls")
    >>> model = PairFeatureSVC().fit(pairs[::2], fits[::2], size)
    >>> bool((model.predict(pairs[1::2]) == fits[1::2]).all())
    True
    """

    _parameter_constraints: ClassVar[dict] = {
        "C": [Interval(Real, 0, None, closed="neither")],
        "gamma": [StrOptions({"scale", "auto"}), Interval(Real, 0, None, closed="neither")],
    }

    def __init__(self, *, C: float = 10.0, gamma: str | float = "scale") -> None:
        self.C = C
        self.gamma = gamma

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(
        self, X: Any, y: Any, row_features: FeatureMap | None = None, col_features: FeatureMap | None = None
    ) -> PairFeatureSVC:
        """Learn the categories ``y`` of the pairs ``X`` from the entities' side features.

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            (row entity, column entity) of each observed cell.
        y : array-like of shape (n_cells,)
            The category of each cell.
        row_features : dict
            Entity → numeric vector (required: this baseline has nothing else).
        col_features : dict or None, default=None
            The column entities' vectors; None: the row entities' map. A side none of whose entities has a
            vector is encoded by identity (one indicator per entity).

        Returns
        -------
        self : PairFeatureSVC
            The fitted estimator.
        """
        pairs = check_pairs(X)
        self.classes_, z, _ = check_labels(y, len(pairs))
        self._rows = check_features(row_features, "row")
        self._cols = check_features(col_features, "column") if col_features is not None else self._rows
        if not self._rows and not self._cols:
            raise ValueError("PairFeatureSVC needs side features")
        # a side none of whose entities has features (the (action, role) columns of roar.action_object) is
        # encoded by identity: without it "cut" and "stir with" would look the same to the SVC
        self._identity = {
            column: {e: i for i, e in enumerate(dict.fromkeys(pairs[:, column].tolist()))}
            for side, column in ((self._rows, 0), (self._cols, 1))
            if not any(e in side for e in pairs[:, column].tolist())
        }
        design = self._design(pairs)
        self.scaler_ = StandardScaler().fit(design)
        self.svc_ = None
        if len(self.classes_) > 1:
            self.svc_ = SVC(C=self.C, gamma=self.gamma).fit(self.scaler_.transform(design), z)
        self.n_features_in_ = 2
        return self

    def _design(self, pairs: np.ndarray) -> np.ndarray:
        parts = []
        for side, column in ((self._rows, 0), (self._cols, 1)):
            if column in self._identity:
                index = self._identity[column]
                onehot = np.zeros((len(pairs), len(index)))
                for row, entity in enumerate(pairs[:, column].tolist()):
                    if entity in index:
                        onehot[row, index[entity]] = 1.0
                parts.append(onehot)
            elif side:
                mean = np.mean(list(side.values()), axis=0)
                parts.append(np.array([side.get(e, mean) for e in pairs[:, column]]))
        return np.hstack(parts)

    def decision_function(self, X: Any) -> np.ndarray:
        """One-vs-rest scores (n, k); a two-category problem gives (−s/2, s/2)."""
        check_is_fitted(self, "classes_")
        pairs = check_pairs(X)
        if self.svc_ is None:
            return np.zeros((len(pairs), 1))
        scores = self.svc_.decision_function(self.scaler_.transform(self._design(pairs)))
        if scores.ndim == 1:
            scores = np.column_stack([-scores / 2, scores / 2])
        return scores

    def predict_proba(self, X: Any) -> np.ndarray:
        """Softmax of the scores (uncalibrated: the model selection calibrates them)."""
        return softmax_rows(self.decision_function(X), 1.0)

    def predict(self, X: Any) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]


class MarginalFrequency(ClassifierMixin, BaseEstimator):
    """p(t | i, j) ∝ n_i(t) + n_j(t) + m·π_t: the row's and the column's category counts, smoothed.

    Parameters
    ----------
    smoothing : float, default=1.0
        m, the prior's weight in pseudo-observations (one: a single observation
        of a row is worth as much as the whole table's frequencies).

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The categories seen in ``fit``.
    class_prior_ : ndarray of shape (k,)
        π, their frequencies among the observed cells.
    row_space_, col_space_ : Space
        The row and column entities seen in ``fit``.
    row_counts_, col_counts_ : ndarray of shape (n_entities, k)
        Category counts per row / column entity.
    n_features_in_ : int
        Always 2: a pair (row entity, column entity).

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.baselines import MarginalFrequency
    >>> pairs = np.array([("ball", "cup"), ("ball", "box"), ("cup", "box")], dtype=object)
    >>> model = MarginalFrequency().fit(pairs, ["tumbled", "tumbled", "stacked"])
    >>> model.predict(np.array([("ball", "plate")], dtype=object)).tolist()  # the ball's row decides
    ['tumbled']
    """

    _parameter_constraints: ClassVar[dict] = {"smoothing": [Interval(Real, 0, None, closed="neither")]}

    def __init__(self, *, smoothing: float = 1.0) -> None:
        self.smoothing = smoothing

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(
        self, X: Any, y: Any, row_features: FeatureMap | None = None, col_features: FeatureMap | None = None
    ) -> MarginalFrequency:
        """Count the categories of each row and column entity.

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            (row entity, column entity) of each observed cell.
        y : array-like of shape (n_cells,)
            The category of each cell.
        row_features, col_features : dict or None, default=None
            Ignored (the same signature as the other relation learners).

        Returns
        -------
        self : MarginalFrequency
            The fitted estimator.
        """
        pairs = check_pairs(X)
        self.classes_, z, _ = check_labels(y, len(pairs))
        k = len(self.classes_)
        self.row_space_, self.col_space_ = Space.of(pairs[:, 0]), Space.of(pairs[:, 1])
        r, c = self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])
        self.class_prior_ = np.bincount(z, minlength=k) / len(z)
        self.row_counts_ = np.zeros((len(self.row_space_.names), k))
        self.col_counts_ = np.zeros((len(self.col_space_.names), k))
        np.add.at(self.row_counts_, (r, z), 1.0)
        np.add.at(self.col_counts_, (c, z), 1.0)
        self.n_features_in_ = 2
        return self

    def predict_proba(self, X: Any) -> np.ndarray:
        check_is_fitted(self, "classes_")
        pairs = check_pairs(X)
        r, c = self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])
        counts = np.tile(self.smoothing * self.class_prior_, (len(pairs), 1))
        counts[r >= 0] += self.row_counts_[r[r >= 0]]
        counts[c >= 0] += self.col_counts_[c[c >= 0]]
        return counts / counts.sum(axis=1, keepdims=True)

    def decision_function(self, X: Any) -> np.ndarray:
        return np.log(self.predict_proba(X))

    def predict(self, X: Any) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]
