"""Knowledge Propagation (KnowPropC / MMMVR): predicting a sparse relation matrix.

Given observed triples (row entity b, column entity u, category z) -- the
effect of stacking u on b, whether object b affords action-role u -- predict
the category of every other cell, with a probability and a confidence.

The model (derived from eq. 2–8 of "Knowledge Propagation and Relation
Learning for Predicting Action Effects", with the printed typos fixed) is a
max-margin regression from the pair to the category's feature vector:

    F(b, u, z) = ⟨φ_Z(z), W (φ_B(b) ⊗ φ_U(u))⟩,   min ½‖W‖² + C Σ ξ
    s.t. F(b_i, u_i, z_i) ≥ 1 − ξ_i.

Its dual is the shared core (roar.learners.mmr) with

    Q_ij = K_B(b_i, b_j) · K_U(u_i, u_j) · K_Z(z_i, z_j),

and the prediction of eq. (8) is s_t(b̂, û) = Σ_i α_i K_Z(t, z_i) K_B(b_i, b̂) K_U(u_i, û):
the superposition of every path from (b̂, û) to an observed pair, weighted by
how similar the entities are. The entity kernels mix

* the identity (the object id of the paper),
* a kernel on *relation profiles*: each entity's row (and, when rows and
  columns are the same set, also its column) of the observed matrix, one-hot
  and centred per cell, so entities that behaved alike are alike,
* optionally a kernel on side features (sizes, shape histograms), which is
  what lets an entity with no observation at all be predicted (cold start).

``coupling="poly"`` is the paper's eq. (6) instead: one learner per row entity
(K_B = identity, so Q is block diagonal), coupled by a slack shared per column
(Σ_b α_bu ≤ C). It scales linearly in the number of observations and is the
default for large problems (``coupling="auto"``); ``symmetric=True`` also fits
the transposed problem (one learner per column) and averages the two.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from roar.learners.calibration import fit_temperature, softmax_rows
from roar.learners.kernels import kernel_matrix, normalize
from roar.learners.mmr import DualSolution, HadamardKernel, solve_dual
from roar.learners.pairs import FeatureMap, Space
from roar.learners.pairs import check_features as _check_features
from roar.learners.pairs import check_pairs as _check_pairs
from roar.learners.pairs import ordered as _ordered

OVR_OUTPUT = np.array([[1.0, -1.0], [-1.0, 1.0]])  # ±1 labels: "is category t" or not


@dataclass
class _Fitted:
    """One solved dual: enough to score any pair of known entities.

    ``rows``/``cols``/``labels`` index the training cells in the solver's
    order; ``order`` maps that order back to the caller's (poly coupling sorts
    by row to make Q block diagonal).
    """

    rows: np.ndarray
    cols: np.ndarray
    labels: np.ndarray  # output index of each training cell (category, or 0/1 for one-vs-rest)
    order: np.ndarray
    alpha: np.ndarray
    row_kernel: np.ndarray
    col_kernel: np.ndarray
    output_kernel: np.ndarray
    offset: float
    solution: DualSolution
    transposed: bool = False
    row_identity: bool = False  # poly coupling: K_B is the identity, so the product with it is skipped

    def alpha_in_input_order(self) -> np.ndarray:
        alpha = np.empty_like(self.alpha)
        alpha[self.order] = self.alpha
        return alpha

    def scores(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Eq. (8): s_t = Σ_i α_i K_Z(t, z_i) (K_B(b_i, b̂) K_U(u_i, û) + offset)."""
        if self.transposed:
            rows, cols = cols, rows
        k = self.output_kernel.shape[0]
        out = np.zeros((len(rows), k))
        unique_rows, where = np.unique(rows, return_inverse=True)
        n_rows, n_cols = self.row_kernel.shape[0], self.col_kernel.shape[0]
        for c in range(k):
            mask = (self.labels == c) & (self.alpha > 0)
            if not mask.any():
                continue
            A = sp.csr_matrix((self.alpha[mask], (self.rows[mask], self.cols[mask])), shape=(n_rows, n_cols))
            # S[b̂, û] = Σ_b K_B[b̂, b] (A K_U)[b, û], only for the rows asked for
            if self.row_identity:  # a dense n × n product with the identity cost 2 GFlop a category at n = 1000
                S = np.asarray(A[unique_rows] @ self.col_kernel)
            else:
                S = self.row_kernel[unique_rows] @ np.asarray(A @ self.col_kernel)
            contribution = S[where, cols] + self.offset * self.alpha[mask].sum()
            out += contribution[:, None] * self.output_kernel[:, c][None, :]
        return out


class KnowledgePropagation(ClassifierMixin, BaseEstimator):
    """Predict the categories of the missing cells of a relation matrix.

    ``X`` holds (row entity, column entity) pairs of observed cells and ``y``
    their categories; entities are any hashable names. The model is the
    max-margin regression of the module docstring.

    Parameters
    ----------
    C : float, default=3.0
        Box bound of the dual (inverse regularisation).
    coupling : {"auto", "tensor", "poly"}, default="auto"
        "tensor" (eq. 2–4, product kernel over rows and columns), "poly"
        (eq. 6, one learner per row with a per-column shared slack) or
        "auto" (tensor up to ``tensor_limit`` observations, poly beyond).
    relation_kernel : {"linear", "rbf", "polynomial"}, default="linear"
        Kernel on relation profiles ("linear" is the cosine).
    side_kernel : {"rbf", "linear", "polynomial"}, default="rbf"
        Kernel on side features.
    identity_weight : float, default=0.0
        Weight of the identity in the entity kernel.
    relation_weight : float, default=0.5
        Weight of the relation-profile kernel.
    side_weight : float, default=1.0
        Weight of the side-feature kernel.
    marginal_weight : float, default=0.0
        Constant added to each entity kernel, so that (K_B + m)(K_U + m)
        also contains row-only, column-only and bias terms: an effect that
        depends on one object alone is learnt from every pair that shares it.
    relation_shrinkage : float or "auto", default="auto"
        Pseudo-count λ of the relation kernel's cosine,
        G_ij / sqrt((G_ii + λ)(G_jj + λ)): profiles built from few
        observations count for little. "auto": 20 with side features, 0.5
        without (there is nothing to fall back on).
    propagation_rounds : int, default=0
        Refits on the matrix completed by the previous fit's scores.
    output_kernel : {"centered", "identity"}, default="centered"
        For ``multiclass="joint"``: one-hot minus 1/k (votes for the observed
        category and against the others) or the identity.
    multiclass : {"ovr", "joint"}, default="ovr"
        "ovr": one dual per category with ±1 outputs; "joint": a single dual
        over all categories with the output kernel above.
    bias : float, default=1.0
        Constant β added to the pair kernel, (K_B K_U + β) K_Z: a regularised
        bias, which matters when the categories are unbalanced.
    shared_slack : {"row", "column"} or None, default=None
        Share one slack per row / column entity (grouped bounds Σ α ≤ C).
        Poly coupling always shares per column.
    symmetric : bool, default=False
        Poly coupling: also learn rows and columns swapped, average the scores.
    same_entities : "auto" or bool, default="auto"
        Whether rows and columns are one set of entities ("auto": if any
        entity appears on both sides).
    calibrate : bool, default=True
        Fit a softmax temperature on internal cross-validation (else T = 1).
    calibration_folds : int, default=3
        Folds of that cross-validation.
    tensor_limit : int, default=5000
        Most observations for the tensor coupling under ``coupling="auto"``.
    tol : float, default=1e-2
        The dual solver stops when the largest KKT violation is below.
    max_sweeps : int, default=300
        The dual solver's limit on sweeps.
    warm_start : bool, default=False
        Start the solver from the previous fit's multipliers (matched by cell).
    random_state : int or None, default=None
        Seeds the solver's coordinate order and the calibration folds.

    Attributes
    ----------
    classes_ : ndarray of shape (n_classes,)
        The categories seen in ``fit``.
    class_prior_ : ndarray of shape (n_classes,)
        Their frequencies among the observed cells.
    coupling_ : str
        The coupling in use ("tensor" or "poly").
    same_entities_ : bool
        Whether rows and columns share one entity space.
    row_space_, col_space_ : Space
        The entities known to the model (observed or with side features).
    output_kernel_ : ndarray of shape (n_classes, n_classes)
        The output kernel K_Z.
    solutions_ : list of DualSolution
        Every solved dual, with its sweeps and KKT violation.
    n_sweeps_ : int
        Solver sweeps over all duals.
    temperature_ : float
        The softmax temperature of ``predict_proba``.
    cv_accuracy_ : float or None
        Accuracy of the calibration folds' held-out predictions.
    n_features_in_ : int
        Always 2: a pair (row entity, column entity).

    See Also
    --------
    RelationalFactorization : a low-rank factorization of the same matrices.

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners import KnowledgePropagation
    >>> rng = np.random.default_rng(0)
    >>> kind = rng.integers(0, 2, size=20)  # two kinds of object: a cell is "same" when the kinds agree
    >>> pairs = np.array([(a, b) for a in range(20) for b in range(20) if a != b])
    >>> effect = np.where(kind[pairs[:, 0]] == kind[pairs[:, 1]], "same", "other")
    >>> train = rng.random(len(pairs)) < 0.3
    >>> model = KnowledgePropagation(random_state=0).fit(pairs[train], effect[train])
    >>> bool((model.predict(pairs[~train]) == effect[~train]).mean() > 0.8)
    True
    """

    _parameter_constraints: ClassVar[dict] = {
        "C": [Interval(Real, 0, None, closed="neither")],
        "coupling": [StrOptions({"auto", "tensor", "poly"})],
        "relation_kernel": [StrOptions({"linear", "rbf", "polynomial"})],
        "side_kernel": [StrOptions({"rbf", "linear", "polynomial"})],
        "identity_weight": [Interval(Real, 0, None, closed="left")],
        "relation_weight": [Interval(Real, 0, None, closed="left")],
        "side_weight": [Interval(Real, 0, None, closed="left")],
        "marginal_weight": [Interval(Real, 0, None, closed="left")],
        "relation_shrinkage": [Interval(Real, 0, None, closed="left"), StrOptions({"auto"})],
        "propagation_rounds": [Interval(Integral, 0, None, closed="left")],
        "output_kernel": [StrOptions({"centered", "identity"})],
        "multiclass": [StrOptions({"ovr", "joint"})],
        "bias": [Interval(Real, 0, None, closed="left")],
        "shared_slack": [StrOptions({"row", "column"}), None],
        "symmetric": ["boolean"],
        "same_entities": [StrOptions({"auto"}), "boolean"],
        "calibrate": ["boolean"],
        "calibration_folds": [Interval(Integral, 2, None, closed="left")],
        "tensor_limit": [Interval(Integral, 0, None, closed="left")],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "max_sweeps": [Interval(Integral, 1, None, closed="left")],
        "warm_start": ["boolean"],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    def __init__(
        self,
        C: float = 3.0,
        coupling: str = "auto",
        relation_kernel: str = "linear",
        side_kernel: str = "rbf",
        identity_weight: float = 0.0,
        relation_weight: float = 0.5,
        side_weight: float = 1.0,
        marginal_weight: float = 0.0,
        relation_shrinkage: float | str = "auto",
        propagation_rounds: int = 0,
        output_kernel: str = "centered",
        multiclass: str = "ovr",
        bias: float = 1.0,
        shared_slack: str | None = None,
        symmetric: bool = False,
        same_entities: str | bool = "auto",
        calibrate: bool = True,
        calibration_folds: int = 3,
        tensor_limit: int = 5000,
        tol: float = 1e-2,
        max_sweeps: int = 300,
        warm_start: bool = False,
        random_state: int | None = None,
    ) -> None:
        self.C = C
        self.coupling = coupling
        self.relation_kernel = relation_kernel
        self.side_kernel = side_kernel
        self.identity_weight = identity_weight
        self.relation_weight = relation_weight
        self.side_weight = side_weight
        self.marginal_weight = marginal_weight
        self.relation_shrinkage = relation_shrinkage
        self.propagation_rounds = propagation_rounds
        self.output_kernel = output_kernel
        self.multiclass = multiclass
        self.bias = bias
        self.shared_slack = shared_slack
        self.symmetric = symmetric
        self.same_entities = same_entities
        self.calibrate = calibrate
        self.calibration_folds = calibration_folds
        self.tensor_limit = tensor_limit
        self.tol = tol
        self.max_sweeps = max_sweeps
        self.warm_start = warm_start
        self.random_state = random_state

    # ------------------------------------------------------------------ fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(
        self, X: Any, y: Any, row_features: FeatureMap | None = None, col_features: FeatureMap | None = None
    ) -> KnowledgePropagation:
        """Learn from observed cells ``X`` (pairs) with categories ``y``.

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            (row entity, column entity) of each observed cell.
        y : array-like of shape (n_cells,)
            The category of each cell (no None or NaN: leave unknown cells out).
        row_features, col_features : dict or None, default=None
            Entity → numeric vector. An entity that appears only here (no
            observation) can still be predicted (cold start).

        Returns
        -------
        self : KnowledgePropagation
            The fitted estimator.
        """
        previous = self._previous_alphas() if self.warm_start else None
        pairs = _check_pairs(X)
        labels = np.asarray(y, dtype=object).ravel()
        if len(pairs) == 0:
            raise ValueError("cannot fit on an empty set of observations")
        if len(labels) != len(pairs):
            raise ValueError(f"X has {len(pairs)} pairs but y has {len(labels)} labels")
        for value in labels:
            if value is None or (isinstance(value, float) and np.isnan(value)):
                raise ValueError("y must not contain None or NaN (leave unknown cells out of X)")
        values = np.asarray(labels.tolist()) if len({type(v) for v in labels}) == 1 else labels
        try:
            self.classes_ = np.unique(values)
        except TypeError as exc:
            raise ValueError("y mixes incomparable category types") from exc
        z = np.searchsorted(self.classes_, values)
        self.class_prior_ = np.bincount(z, minlength=len(self.classes_)) / len(z)
        rows_f = _check_features(row_features, "row")
        cols_f = _check_features(col_features, "column")

        same = self.same_entities
        if same == "auto":
            same = bool(set(pairs[:, 0]) & set(pairs[:, 1]))
        self.same_entities_ = bool(same)
        if self.same_entities_:
            names = _ordered([*pairs[:, 0], *pairs[:, 1], *rows_f, *cols_f])
            space = Space(names, {n: i for i, n in enumerate(names)})
            self.row_space_ = self.col_space_ = space
            side = {**cols_f, **rows_f}
            self._row_side, self._col_side = side, side
        else:
            rnames = _ordered([*pairs[:, 0], *rows_f])
            cnames = _ordered([*pairs[:, 1], *cols_f])
            self.row_space_ = Space(rnames, {n: i for i, n in enumerate(rnames)})
            self.col_space_ = Space(cnames, {n: i for i, n in enumerate(cnames)})
            self._row_side, self._col_side = rows_f, cols_f
        r = np.array([self.row_space_.index[e] for e in pairs[:, 0]], dtype=np.int64)
        c = np.array([self.col_space_.index[e] for e in pairs[:, 1]], dtype=np.int64)
        k = len(self.classes_)
        self.output_kernel_ = self._output_kernel(k)
        self.coupling_ = self.coupling
        if self.coupling == "auto":
            self.coupling_ = "tensor" if len(pairs) <= self.tensor_limit else "poly"

        n_duals = 1 if self.multiclass == "joint" else k
        alpha0 = self._warm_alpha(previous, pairs, labels, n_duals)
        self._models = self._train(r, c, z, alpha0)
        self.solutions_ = [f.solution for orientation in self._models for f in orientation]
        self.n_sweeps_ = sum(s.sweeps for s in self.solutions_)
        self._train_cells = {(a, b): zz for a, b, zz in zip(r.tolist(), c.tolist(), z.tolist(), strict=True)}
        self._train_keys = (pairs, labels)
        self.temperature_ = 1.0
        self.cv_accuracy_: float | None = None
        if self.calibrate and k > 1 and len(pairs) >= 10 * self.calibration_folds:
            self.temperature_ = self._calibration_temperature(r, c, z)
        self.n_features_in_ = 2
        return self

    def _output_kernel(self, k: int) -> np.ndarray:
        if self.output_kernel == "identity" or k == 1:
            return np.eye(k)
        return np.eye(k) - 1.0 / k

    def _previous_alphas(self) -> dict[tuple[Any, Any, Any], list[float]] | None:
        """The last fit's multipliers keyed by (row entity, column entity, category), for warm starts."""
        models = getattr(self, "_models", None)
        if not models:
            return None
        pairs, labels = self._train_keys
        alphas = [f.alpha_in_input_order() for f in models[0]]
        return {
            (a, b, zz): [float(al[i]) for al in alphas]
            for i, ((a, b), zz) in enumerate(zip(pairs.tolist(), labels.tolist(), strict=True))
        }

    @staticmethod
    def _warm_alpha(previous, pairs: np.ndarray, labels: np.ndarray, n_duals: int) -> list[np.ndarray] | None:
        if previous is None:
            return None
        zero = [0.0] * n_duals
        rows = [previous.get((a, b, zz), zero) for (a, b), zz in zip(pairs.tolist(), labels.tolist(), strict=True)]
        matrix = np.array(rows, dtype=np.float64).reshape(len(rows), n_duals)
        return [matrix[:, j] for j in range(n_duals)]

    def _entity_kernel(self, space: Space, profiles: sp.csr_matrix, side: dict[Hashable, np.ndarray]) -> np.ndarray:
        n = len(space.names)
        parts, weights = [], []
        if self.identity_weight > 0:
            parts.append(np.eye(n))
            weights.append(self.identity_weight)
        if self.relation_weight > 0:
            gram = self._gram_kernel((profiles @ profiles.T).toarray(), self.relation_kernel)
            # shrunk cosine: an entity seen a few times is only a little like itself or anyone
            d = np.sqrt(np.clip(np.diag(gram), 0.0, None) + self._shrinkage(side))
            parts.append(gram / d[:, None] / d[None, :])
            weights.append(self.relation_weight)
        if self.side_weight > 0 and side:
            known = np.array([e in side for e in space.names])
            F = np.array([side[e] for e in space.names if e in side])
            F = (F - F.mean(axis=0)) / np.where(F.std(axis=0) > 0, F.std(axis=0), 1.0)
            K = np.zeros((n, n))
            K[np.ix_(known, known)] = normalize(kernel_matrix(F, kind=self.side_kernel))  # type: ignore[arg-type]
            parts.append(K)
            weights.append(self.side_weight)
        if not parts:
            raise ValueError("all kernel weights are zero")
        total = float(sum(weights))
        combined = np.sum([w * p for w, p in zip(weights, parts, strict=True)], axis=0) / total
        return combined + self.marginal_weight

    def _shrinkage(self, side: dict) -> float:
        if self.relation_shrinkage != "auto":
            return float(self.relation_shrinkage)
        # with side features a sparse profile defers to them; without, there is nothing to defer to
        return 20.0 if side and self.side_weight > 0 else 0.5

    @staticmethod
    def _gram_kernel(gram: np.ndarray, kind: str) -> np.ndarray:
        if kind == "linear":
            return gram
        d = np.diag(gram)
        if kind == "rbf":
            sq = np.clip(d[:, None] + d[None, :] - 2 * gram, 0, None)
            positive = sq[sq > 0]
            gamma = 1.0 / np.median(positive) if positive.size else 1.0
            return np.exp(-gamma * sq) * ((d[:, None] > 0) & (d[None, :] > 0))
        if kind == "polynomial":
            return (gram + 1.0) ** 2 * ((d[:, None] > 0) & (d[None, :] > 0))
        raise ValueError(f"unknown relation kernel '{kind}'")

    def _profiles(self, r: np.ndarray, c: np.ndarray, z: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """One-hot, per-cell centred relation profiles of the row and the column entities."""
        k = len(self.classes_)
        n_rows, n_cols = len(self.row_space_.names), len(self.col_space_.names)
        if k > 1:
            onehot = np.full((len(z), k), -1.0 / k)
            onehot[np.arange(len(z)), z] += 1.0
        else:
            onehot = np.ones((len(z), 1))
        rows_idx = np.repeat(r, k)
        cols_idx = np.repeat(c, k)
        cat = np.tile(np.arange(k), len(z))
        vals = onehot.ravel()
        row_profile = sp.csr_matrix((vals, (rows_idx, cols_idx * k + cat)), shape=(n_rows, n_cols * k))
        col_profile = sp.csr_matrix((vals, (cols_idx, rows_idx * k + cat)), shape=(n_cols, n_rows * k))
        return row_profile, col_profile

    def _kernels(
        self, r: np.ndarray, c: np.ndarray, z: np.ndarray, completed: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if completed is None:
            row_profile, col_profile = self._profiles(r, c, z)
        else:
            n_rows, n_cols, k = completed.shape
            row_profile = sp.csr_matrix(completed.reshape(n_rows, n_cols * k))
            col_profile = sp.csr_matrix(completed.transpose(1, 0, 2).reshape(n_cols, n_rows * k))
        if self.same_entities_:
            both = sp.hstack([row_profile, col_profile]).tocsr()
            K = self._entity_kernel(self.row_space_, both, self._row_side)
            return K, K
        return (
            self._entity_kernel(self.row_space_, row_profile, self._row_side),
            self._entity_kernel(self.col_space_, col_profile, self._col_side),
        )

    def _train(self, r: np.ndarray, c: np.ndarray, z: np.ndarray, alpha0: list[np.ndarray] | None):
        """Fit every dual; returns orientations (one, or two when symmetric), each a list of _Fitted."""
        models = self._train_once(r, c, z, alpha0, None)
        for _ in range(self.propagation_rounds):
            warm = [f.alpha_in_input_order() for f in models[0]]
            models = self._train_once(r, c, z, warm, self._completed(models, r, c, z))
        return models

    def _completed(self, models, r: np.ndarray, c: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The whole matrix as the current model sees it: observed cells one-hot, the rest its eq. (8) scores."""
        n_rows, n_cols = len(self.row_space_.names), len(self.col_space_.names)
        k = len(self.classes_)
        grid_r, grid_c = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
        completed = self._score(models, grid_r.ravel(), grid_c.ravel()).reshape(n_rows, n_cols, k)
        observed = np.zeros((len(z), k)) - (1.0 / k if k > 1 else 0.0)
        observed[np.arange(len(z)), z] += 1.0
        completed[r, c] = observed
        return completed

    def _train_once(self, r, c, z, alpha0: list[np.ndarray] | None, completed: np.ndarray | None):
        K_rows, K_cols = self._kernels(r, c, z, completed)
        if self.coupling_ == "tensor":
            groups = {"row": r, "column": c, None: None}[self.shared_slack]
            return [self._solve_all(r, c, z, K_rows, K_cols, groups, None, alpha0, transposed=False)]
        # poly-learning (eq. 6): one learner per row entity, a slack shared per column entity
        orientations = [self._solve_all(r, c, z, np.eye(len(K_rows)), K_cols, c, r, alpha0, transposed=False)]
        if self.symmetric:
            orientations.append(self._solve_all(c, r, z, np.eye(len(K_cols)), K_rows, r, c, None, transposed=True))
        for orientation in orientations:
            for fitted in orientation:
                fitted.row_identity = True
        return orientations

    def _solve_all(self, r, c, z, K_rows, K_cols, groups, blocks, alpha0, transposed) -> list[_Fitted]:
        """One joint dual (all categories at once) or one dual per category (one-vs-rest)."""
        order = np.arange(len(z)) if blocks is None else np.argsort(blocks, kind="stable")
        r, c, z = r[order], c[order], z[order]
        groups = None if groups is None else np.asarray(groups)[order]
        blocks = None if blocks is None else np.asarray(blocks)[order]
        if self.multiclass == "joint":
            targets = [(z, self.output_kernel_)]
        else:
            targets = [((z == t).astype(np.int64), OVR_OUTPUT) for t in range(len(self.classes_))]
        offset = self.bias
        if blocks is not None:
            # per-row learners each get their own bias; a shared offset would couple the blocks
            K_cols, offset = K_cols + self.bias, 0.0
        fitted = []
        for position, (labels, output) in enumerate(targets):
            start = None if alpha0 is None else alpha0[position][order]
            kernel = HadamardKernel((K_rows, K_cols, output), (r, c, labels), offset=offset)
            solution = solve_dual(
                kernel,
                q=1.0,
                C=self.C,
                groups=groups,
                group_caps=self.C,
                blocks=blocks,
                alpha0=start,
                tol=self.tol,
                max_sweeps=self.max_sweeps,
                random_state=0 if self.random_state is None else int(self.random_state),
            )
            fitted.append(
                _Fitted(r, c, labels, order, solution.alpha, K_rows, K_cols, output, offset, solution, transposed)
            )
        return fitted

    def _calibration_temperature(self, r: np.ndarray, c: np.ndarray, z: np.ndarray) -> float:
        rng = np.random.default_rng(self.random_state)
        folds = rng.permutation(len(z)) % self.calibration_folds
        held_scores = np.zeros((len(z), len(self.classes_)))
        full = [f.alpha_in_input_order() for f in self._models[0]]
        for fold in range(self.calibration_folds):
            train, test = folds != fold, folds == fold
            # warm start from the full fit: the fold's optimum is close to it
            models = self._train(r[train], c[train], z[train], [alpha[train] for alpha in full])
            held_scores[test] = self._score(models, r[test], c[test])
        self.cv_accuracy_ = float((held_scores.argmax(axis=1) == z).mean())
        return fit_temperature(held_scores, z)

    def _score(self, models, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Scores per category, averaged over orientations (symmetric poly coupling)."""
        total = np.zeros((len(r), len(self.classes_)))
        for orientation in models:
            if self.multiclass == "joint":
                total += orientation[0].scores(r, c)
            else:
                total += np.column_stack([f.scores(r, c)[:, 1] for f in orientation])
        return total / len(models)

    # ------------------------------------------------------------------ predict
    def _indices(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """Entity indices of the pairs, −1 for an entity never seen in fit (no observation, no features)."""
        check_is_fitted(self, "classes_")
        pairs = _check_pairs(X)
        return self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])

    def decision_function(self, X: Any) -> np.ndarray:
        """Eq. (8) scores, one column per category in ``classes_`` order.

        A pair with an entity never seen in fit has no path to any observation;
        it scores T·log π (π the category frequencies), so its probability is
        exactly the prior: an answer, with the confidence the data allow.
        """
        r, c = self._indices(X)
        known = (r >= 0) & (c >= 0)
        scores = np.empty((len(r), len(self.classes_)))
        scores[known] = self._score(self._models, r[known], c[known])
        scores[~known] = self.temperature_ * np.log(self.class_prior_)
        return scores

    def predict_proba(self, X: Any) -> np.ndarray:
        """Calibrated probabilities softmax(scores / temperature_), columns in ``classes_`` order."""
        return softmax_rows(self.decision_function(X), self.temperature_)

    def predict(self, X: Any) -> np.ndarray:
        scores = self.decision_function(X)
        return self.classes_[np.argmax(scores, axis=1)]

    def confidence(self, X: Any) -> np.ndarray:
        """The probability that the predicted category is right (the calibrated maximum).

        Section II-D ranks by p_max − 1/k; subtracting a constant does not
        change that ranking, and ROAR's confidence means "probability right".
        """
        return self.predict_proba(X).max(axis=1)

    # ------------------------------------------------------------------ active learning
    def untried_pairs(self) -> list[tuple[Hashable, Hashable]]:
        """Every (row, column) pair of known entities that has no observation (no self-pairs)."""
        check_is_fitted(self, "classes_")
        rows, cols = self.row_space_.names, self.col_space_.names
        grid_r, grid_c = np.meshgrid(np.arange(len(rows)), np.arange(len(cols)), indexing="ij")
        mask = np.ones(grid_r.shape, dtype=bool)
        for a, b in self._train_cells:
            mask[a, b] = False
        if self.same_entities_:
            np.fill_diagonal(mask, False)
        return [(rows[a], cols[b]) for a, b in zip(grid_r[mask].tolist(), grid_c[mask].tolist(), strict=True)]

    def suggest(
        self, n: int, candidates: Iterable[tuple[Hashable, Hashable]] | None = None, diversity: float = 0.0
    ) -> list[tuple[Hashable, Hashable]]:
        """The ``n`` untried pairs to try next: lowest confidence first (section II-D).

        With ``diversity`` > 0 the batch is chosen greedily, adding
        ``diversity`` × (similarity to the pairs already chosen) to each
        candidate's confidence; similarity is one minus the affordance distance
        of the bootstrapping paper (the fraction of predicted categories two
        entities differ in, over all columns / rows), so one batch does not
        spend its budget on near-identical objects.
        """
        if int(n) != n or n < 1:
            raise ValueError("n must be a positive integer")
        pool = self.untried_pairs() if candidates is None else [(a, b) for a, b in candidates]
        if not pool:
            return []
        conf = self.confidence(np.array(pool, dtype=object))
        if diversity <= 0:
            order = np.argsort(conf, kind="stable")[:n]
            return [pool[i] for i in order]
        r, c = self._indices(np.array(pool, dtype=object))
        row_dist, col_dist = self._affordance_distances()
        penalty = np.zeros(len(pool))
        chosen: list[int] = []
        for _ in range(min(n, len(pool))):
            score = conf + diversity * penalty
            score[chosen] = np.inf
            pick = int(np.argmin(score))
            chosen.append(pick)
            similarity = 1.0 - 0.5 * (row_dist[r, r[pick]] + col_dist[c, c[pick]])
            penalty = np.maximum(penalty, similarity)
        return [pool[i] for i in chosen]

    def _affordance_distances(self) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = len(self.row_space_.names), len(self.col_space_.names)
        grid_r, grid_c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        predicted = np.argmax(self._score(self._models, grid_r.ravel(), grid_c.ravel()), axis=1).reshape(rows, cols)
        # Two objects are close when the model predicts the same class for them in many columns: the
        # one-hot agreement counts, summed over classes (and symmetrically for the columns).
        agree_r = np.zeros((rows, rows))
        agree_c = np.zeros((cols, cols))
        for t in range(len(self.classes_)):
            onehot = (predicted == t).astype(np.float64)
            agree_r += onehot @ onehot.T
            agree_c += onehot.T @ onehot
        return 1.0 - agree_r / cols, 1.0 - agree_c / rows

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.pairwise = False
        tags.input_tags.string = True
        tags.non_deterministic = False
        return tags


__all__ = ["KnowledgePropagation"]
