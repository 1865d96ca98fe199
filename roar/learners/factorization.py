"""RelationalFactorization: a low-rank model of a relation matrix, with side features as a prior.

Each category's score of cell (i, j) is a dot product plus two biases,

    s(i, j, t) = π_t + U_i · V_{j,t} + A_{i,t} + B_{j,t},

π the category frequencies, U_i ∈ R^d a row entity's factor, V_{j,t} a column
entity's factor per category, A and B per-entity category biases (what one
object alone decides: anything released over a ball tumbles). They are fitted
by alternating ridge regressions on the centred one-hot indicators of the
observed cells only (roar.learners.als), so the cost is linear in the observed
cells and a refit can start from the previous factors.

Side features enter as the prior mean of the factors (kernelised PMF /
inductive matrix completion): [U_i, A_i] ~ N(Φ_i W, 1/λ) with Φ an RBF
(Nyström) feature map of entity i's side features and W fitted by ridge
regression in the same alternation (penalty ρλ‖W‖²). An entity with many
observations follows its data; one with few is pulled to what its features
predict; one with none *is* that prediction. An entity without features or
observations has zero factors, so its cells get the marginal of the other
side (or π): the prior, with the low confidence it deserves.

Probabilities are softmax(s / T) with T fitted on held-out cells, so the whole
prediction is "one lookup per entity, a dot product per category, a softmax":
something SQL can evaluate from stored arrays.

Hyper-parameters: the ridge λ (one knob for factors and biases: the same prior
strength per parameter) is chosen on a held-out split of the observed cells by
the multi-class Brier score of the raw scores (the same squared loss the model
is fitted with, so the choice and the fit agree); the rank d is an upper bound
(fixed): with the ridge penalty ½(‖U‖² + ‖V‖²) the product is nuclear-norm
regularised (Srebro et al. 2005), so λ, not d, decides the effective rank and d
only caps the cost, O(d²) per observation and O(d³) per entity.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from roar.learners import als
from roar.learners.calibration import fit_temperature, softmax_rows
from roar.learners.kernels import nystroem_features
from roar.learners.pairs import FeatureMap, Space, check_features, check_labels, check_pairs, entity_spaces

MIN_HELD_OUT = 20  # fewer observed cells: no split, fixed ridge, T = 1 (too little to estimate either)
PROGRESS_AFTER = 10.0  # seconds: a fit running longer logs every sweep (a 10⁶-cell fit takes minutes)
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BinaryScores:
    """A two-category model as one score per cell: s_1 − s_0 = offset + a_i + b_j + u_i · w_j.

    The softmax of two scores is σ(s_1 − s_0), so these arrays (and the
    temperature) are the whole prediction: what a database can store per
    entity and evaluate for any cell with one dot product.
    """

    rows: list[Hashable]
    row_factors: np.ndarray  # u, (n_rows, d)
    row_bias: np.ndarray  # a, (n_rows,)
    cols: list[Hashable]
    col_factors: np.ndarray  # w, (n_cols, d)
    col_bias: np.ndarray  # b, (n_cols,)
    offset: float
    temperature: float


class RelationalFactorization(ClassifierMixin, BaseEstimator):
    """Predict the category of every cell of a relation matrix from a few observed ones.

    Parameters
    ----------
    rank : int, default=16
        Upper bound d on the factors' dimension (the ridge sets the effective rank).
    ridge : float or "auto", default="auto"
        λ of the factors and biases; "auto" picks it from ``ridge_grid`` on a held-out split.
    ridge_grid : tuple of float, default=(0.1, 0.3, 1.0, 3.0, 10.0)
        Candidates for "auto", fitted from the largest down, each warm-started from the last.
    feature_ridge : float or "auto", default="auto"
        ρ: the regression of the factors on side features is penalised by ρλ‖W‖²,
        i.e. kernel ridge regression with regulariser ρ on a unit-diagonal kernel;
        "auto" picks it from ``feature_ridge_grid`` with λ on the held-out split.
    feature_ridge_grid : tuple of float, default=(0.1, 1.0)
        Candidates for "auto" (only searched when there are side features).
    use_features : bool, default=True
        Use side features as the factors' prior mean (else they are ignored).
    max_sweeps : int, default=50
        Maximum ALS sweeps (one column step and one row step each).
    tol : float, default=1e-3
        Stop when a sweep lowers the objective by less than this fraction.
    same_entities : "auto" or bool, default="auto"
        Rows and columns are the same objects (one index; features shared).
    calibrate : bool, default=True
        Fit the softmax temperature on the held-out split (else T = 1).
    validation_fraction : float, default=0.2
        Share of the observed cells held out to choose λ and T.
    warm_start : bool, default=False
        Start from the previous fit's factors (matched by entity name).
    random_state : int or None, default=None
        Seed of the initial factors and of the held-out split.

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The categories seen in ``fit``.
    class_prior_ : ndarray of shape (k,)
        π, the category frequencies of the observed cells.
    same_entities_ : bool
        Whether rows and columns share one entity space.
    row_space_, col_space_ : Space
        Entity names and their index (the same object when ``same_entities_``).
    row_factors_ : ndarray of shape (n_rows, d)
        Row entities' factors.
    row_bias_ : ndarray of shape (n_rows, k)
        Row entities' per-category offsets.
    col_factors_ : ndarray of shape (n_cols, k, d)
        Column entities' factors, one per category.
    col_bias_ : ndarray of shape (n_cols, k)
        Column entities' per-category offsets.
    ridge_, feature_ridge_ : float
        The λ and ρ used for the final fit.
    validation_brier_ : dict
        Held-out Brier score per candidate λ, or (λ, ρ) with side features (empty when no split was made).
    temperature_ : float
        The softmax temperature of ``predict_proba``.
    objective_path_ : list of float
        The objective after every sweep of the final fit (non-increasing).
    n_sweeps_ : int
        ALS sweeps of the final fit.
    generation_ : str
        Identifies this fit; ``refit_touched`` keeps it and counts ``updates_``.
    n_features_in_ : int
        Always 2: a pair (row entity, column entity).

    See Also
    --------
    KnowledgePropagation : a max-margin learner on the same matrices.

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.factorization import RelationalFactorization
    >>> cells = np.array([(i, j) for i in range(12) for j in range(12)], dtype=object)
    >>> labels = np.array(["a" if (i < 6) == (j < 6) else "b" for i, j in cells])
    >>> seen = np.random.default_rng(0).random(len(cells)) < 0.5  # half the cells observed
    >>> model = RelationalFactorization(random_state=0).fit(cells[seen], labels[seen])
    >>> bool((model.predict(cells[~seen]) == labels[~seen]).mean() > 0.9)
    True
    """

    _parameter_constraints: ClassVar[dict] = {
        "rank": [Interval(Integral, 1, None, closed="left")],
        "ridge": [Interval(Real, 0, None, closed="neither"), StrOptions({"auto"})],
        "ridge_grid": ["array-like"],
        "feature_ridge": [Interval(Real, 0, None, closed="neither"), StrOptions({"auto"})],
        "feature_ridge_grid": ["array-like"],
        "use_features": ["boolean"],
        "max_sweeps": [Interval(Integral, 1, None, closed="left")],
        "tol": [Interval(Real, 0, None, closed="left")],
        "same_entities": [StrOptions({"auto"}), "boolean"],
        "calibrate": ["boolean"],
        "validation_fraction": [Interval(Real, 0, 1, closed="neither")],
        "warm_start": ["boolean"],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    def __init__(
        self,
        *,
        rank: int = 16,
        ridge: float | str = "auto",
        ridge_grid: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0, 10.0),
        feature_ridge: float | str = "auto",
        feature_ridge_grid: tuple[float, ...] = (0.1, 1.0),
        use_features: bool = True,
        max_sweeps: int = 50,
        tol: float = 1e-3,
        same_entities: str | bool = "auto",
        calibrate: bool = True,
        validation_fraction: float = 0.2,
        warm_start: bool = False,
        random_state: int | None = None,
    ) -> None:
        self.rank = rank
        self.ridge = ridge
        self.ridge_grid = ridge_grid
        self.feature_ridge = feature_ridge
        self.feature_ridge_grid = feature_ridge_grid
        self.use_features = use_features
        self.max_sweeps = max_sweeps
        self.tol = tol
        self.same_entities = same_entities
        self.calibrate = calibrate
        self.validation_fraction = validation_fraction
        self.warm_start = warm_start
        self.random_state = random_state

    # ------------------------------------------------------------------ fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(
        self, X: Any, y: Any, row_features: FeatureMap | None = None, col_features: FeatureMap | None = None
    ) -> RelationalFactorization:
        """Learn from observed cells ``X`` (pairs) with categories ``y``.

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            (row entity, column entity) of each observed cell.
        y : array-like of shape (n_cells,)
            The category of each cell.
        row_features, col_features : dict or None, default=None
            Entity → numeric vector; an entity that appears only here (no
            observation) is predicted from its features.

        Returns
        -------
        self : RelationalFactorization
            The fitted estimator.
        """
        self._check_grids()
        previous = self._named_factors() if self.warm_start and hasattr(self, "classes_") else None
        pairs = check_pairs(X)
        classes, z, _ = check_labels(y, len(pairs))
        rows_f = check_features(row_features, "row") if self.use_features else {}
        cols_f = check_features(col_features, "column") if self.use_features else {}
        same, self.row_space_, self.col_space_, rside, cside = entity_spaces(pairs, rows_f, cols_f, self.same_entities)
        self.same_entities_ = same
        if previous is not None and not np.array_equal(previous[0], classes):
            previous = None  # the categories changed: old factors mean something else
        self.classes_ = classes
        k = len(classes)
        r, c = self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])
        self.class_prior_ = np.bincount(z, minlength=k) / len(z)
        targets = np.eye(k)[z] - self.class_prior_
        self._phi_rows = _feature_map(self.row_space_, rside, self.random_state)
        self._phi_cols = self._phi_rows if same else _feature_map(self.col_space_, cside, self.random_state)
        start = self._initial(previous)
        self.validation_brier_: dict[float, float] = {}
        self.temperature_ = 1.0
        lam = 1.0 if self.ridge == "auto" else float(self.ridge)
        rho = 1.0 if self.feature_ridge == "auto" else float(self.feature_ridge)
        has_features = self._phi_rows is not None or self._phi_cols is not None
        search = self.ridge == "auto" or (self.feature_ridge == "auto" and has_features)
        if len(z) >= MIN_HELD_OUT and (search or self.calibrate):
            lam, rho, start = self._hold_out(r, c, z, targets, start)
        self.ridge_, self.feature_ridge_ = lam, rho
        self._params, self.objective_path_ = self._als(r, c, targets, start, lam, rho)
        self.row_factors_, self.row_bias_, self.col_factors_, self.col_bias_ = self._params
        self.n_sweeps_ = len(self.objective_path_)
        self._train_cells = set(zip(r.tolist(), c.tolist(), strict=True))
        self._train_labels = (r, c, z)
        self.generation_, self.updates_ = uuid.uuid4().hex, 0
        self.n_features_in_ = 2
        return self

    def _check_grids(self) -> None:
        """The grids' values (their type is checked by the constraints): candidates of a ridge are positive."""
        for name in ("ridge_grid", "feature_ridge_grid"):
            grid = np.asarray(getattr(self, name), dtype=np.float64).ravel()
            if not grid.size or grid.min() <= 0:
                raise ValueError(f"{name} must hold positive values, got {getattr(self, name)!r}")

    def _hold_out(self, r, c, z, targets, start):
        """Choose λ, ρ (when "auto") and T on a held-out split; returns λ, ρ and the factors to start from.

        Each ρ runs a path over λ from the largest down, every fit warm-started
        from the last (a strongly regularised solution is a good start for a
        weaker one, as in glmnet's regularisation path).
        """
        rng = np.random.default_rng(self.random_state)
        held = rng.random(len(z)) < self.validation_fraction
        if held.all() or not held.any():
            held[: max(1, len(z) // 5)] = True
            held[max(1, len(z) // 5) :] = False
        train = ~held
        lams = sorted(self.ridge_grid, reverse=True) if self.ridge == "auto" else [float(self.ridge)]
        has_features = self._phi_rows is not None or self._phi_cols is not None
        if self.feature_ridge != "auto":
            rhos = [float(self.feature_ridge)]
        else:
            rhos = sorted(self.feature_ridge_grid) if has_features else [1.0]
        best = None
        onehot = np.eye(len(self.classes_))[z[held]]
        for rho in rhos:
            params = start
            for lam in lams:
                params, _ = self._als(r[train], c[train], targets[train], params, lam, rho)
                scores = self.class_prior_ + als.cell_scores(r[held], c[held], *params)
                brier = float(((scores - onehot) ** 2).sum(axis=1).mean())
                self.validation_brier_[(lam, rho) if has_features else lam] = brier
                if best is None or brier < best[0]:
                    best = (brier, lam, rho, scores, params)
        _, lam, rho, scores, params = best
        if self.calibrate and len(self.classes_) > 1:
            self.temperature_ = fit_temperature(scores, z[held])
        return lam, rho, params

    def _initial(self, previous):
        d, k = int(self.rank), len(self.classes_)
        rng = np.random.default_rng(self.random_state)
        n_rows, n_cols = len(self.row_space_.names), len(self.col_space_.names)
        U = rng.normal(0.0, 0.1, (n_rows, d))
        V = rng.normal(0.0, 0.1, (n_cols, k, d))
        A, B = np.zeros((n_rows, k)), np.zeros((n_cols, k))
        if previous is not None:
            _, rows, cols, (pU, pA, pV, pB) = previous
            if pU.shape[1] == d:
                for names, index, new, old in ((rows, self.row_space_.index, (U, A), (pU, pA)),
                                               (cols, self.col_space_.index, (V, B), (pV, pB))):  # fmt: skip
                    hits = [(index[n], i) for i, n in enumerate(names) if n in index]
                    if hits:
                        to, frm = np.array(hits).T
                        new[0][to], new[1][to] = old[0][frm], old[1][frm]
        return U, A, V, B

    def _named_factors(self):
        return self.classes_, self.row_space_.names, self.col_space_.names, self._params

    def _als(self, r, c, targets, start, lam: float, rho: float):
        """ALS sweeps from ``start`` (copied) until the objective stalls; returns (factors, objective path)."""
        U, A, V, B = (p.copy() for p in start)
        n_rows, n_cols = len(U), len(V)
        order_r, ptr_r = als.csr_order(r, n_rows)
        order_c, ptr_c = als.csr_order(c, n_cols)
        c_by_row, t_by_row = c[order_r], np.ascontiguousarray(targets[order_r])
        r_by_col, t_by_col = r[order_c], np.ascontiguousarray(targets[order_c])
        all_rows, all_cols = np.arange(n_rows), np.arange(n_cols)
        prior = _Prior(self._phi_rows, self._phi_cols, rho, U.shape, V.shape)
        path: list[float] = []
        started = time.perf_counter()
        for sweep in range(int(self.max_sweeps)):
            als.col_step(ptr_c, r_by_col, t_by_col, U, A, V, B, prior.V, prior.B, lam, lam, all_cols)
            als.row_step(ptr_r, c_by_row, t_by_row, V, B, U, A, prior.U, prior.A, lam, lam, all_rows)
            penalty = prior.update(U, A, V, B)
            path.append(als.objective(r, c, targets, U, A, V, B, prior.means(), lam, lam) + lam * penalty)
            if time.perf_counter() - started > PROGRESS_AFTER:
                log.info("factorisation of %d cells, λ = %g: sweep %d/%d, objective %.6g, %.0f s",
                         len(r), lam, sweep + 1, self.max_sweeps, path[-1], time.perf_counter() - started)  # fmt: skip
            if len(path) > 1 and path[-2] - path[-1] <= self.tol * path[-2]:
                break
        return (U, A, V, B), path

    # ------------------------------------------------------------------ predict
    def _lookup(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        check_is_fitted(self, "classes_")
        pairs = check_pairs(X)
        return self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])

    def decision_function(self, X: Any) -> np.ndarray:
        """Scores s(i, j, t), one column per category; entities never seen score as zero factors (the prior)."""
        r, c = self._lookup(X)
        return self.class_prior_ + als.cell_scores(r, c, *self._params)

    def predict_proba(self, X: Any) -> np.ndarray:
        """softmax(s / temperature_), columns in ``classes_`` order."""
        return softmax_rows(self.decision_function(X), self.temperature_)

    def predict(self, X: Any) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]

    def confidence(self, X: Any) -> np.ndarray:
        """The probability that the predicted category is right (the calibrated maximum)."""
        return self.predict_proba(X).max(axis=1)

    def binary_scores(self) -> BinaryScores:
        """The model as :class:`BinaryScores` (two categories only: classes_[1] against classes_[0])."""
        check_is_fitted(self, "classes_")
        if len(self.classes_) != 2:
            raise ValueError(f"binary_scores needs two categories, the model has {len(self.classes_)}")
        U, A, V, B = self._params
        return BinaryScores(
            rows=list(self.row_space_.names),
            row_factors=U,
            row_bias=A[:, 1] - A[:, 0],
            cols=list(self.col_space_.names),
            col_factors=V[:, 1, :] - V[:, 0, :],
            col_bias=B[:, 1] - B[:, 0],
            offset=float(self.class_prior_[1] - self.class_prior_[0]),
            temperature=float(self.temperature_),
        )

    def refit_touched(self, X: Any, y: Any, sweeps: int = 3) -> RelationalFactorization:
        """Refit after the observed cells changed, solving again only the rows and columns they touch.

        ``X``, ``y`` are *all* observed cells now. A row (column) is touched
        when one of its cells was added, changed its category or was removed,
        or when it is new; only those blocks are re-solved, ``sweeps`` times,
        from the current factors, so the cost follows the change, not the
        table (each re-solved row still sees all of its cells). The category
        frequencies π, λ, ρ and the temperature stay those of the last full
        fit, and untouched entities keep their factors exactly: an
        approximation of a full refit that the next selection (a quarter more
        cells) replaces. A model with side features, or whose categories
        changed, is refitted fully (warm) instead. Sets ``touched_`` to the
        (row names, column names) re-solved and ``removed_`` to the entities
        that no longer have a cell; ``generation_`` (new with every full fit)
        and ``updates_`` (counted since) tell a copy of the factors whether
        applying ``touched_`` brings it up to date.
        """
        check_is_fitted(self, "classes_")
        pairs = check_pairs(X)
        classes, z, _ = check_labels(y, len(pairs))
        if self._phi_rows is not None or self._phi_cols is not None or not np.array_equal(classes, self.classes_):
            self.set_params(ridge=self.ridge_, feature_ridge=self.feature_ridge_, warm_start=True)
            self.fit(X, y)
            self.touched_ = (list(self.row_space_.names), list(self.col_space_.names))
            self.removed_: tuple[list[Hashable], list[Hashable]] = ([], [])
            return self
        old_rows, old_cols, (oU, oA, oV, oB) = self.row_space_, self.col_space_, self._params
        old_labels = self._train_labels
        same, rows, cols, _, _ = entity_spaces(pairs, {}, {}, self.same_entities_)
        r, c = rows.lookup(pairs[:, 0]), cols.lookup(pairs[:, 1])
        U, A = _moved((oU, oA), old_rows, rows)
        V, B = _moved((oV, oB), old_cols, cols)
        # cells as one int64 key in the new index; the old ones mapped there (cells of dropped entities: gone)
        keys = r * len(cols.names) + c
        old_r = rows.lookup(old_rows.names)[old_labels[0]]
        old_c = cols.lookup(old_cols.names)[old_labels[1]]
        kept = (old_r >= 0) & (old_c >= 0)
        old_keys, old_z = old_r[kept] * len(cols.names) + old_c[kept], old_labels[2][kept]
        order = np.argsort(old_keys)
        where = np.searchsorted(old_keys[order], keys)
        found = where < len(old_keys)
        found[found] = old_keys[order][where[found]] == keys[found]
        same_label = np.zeros(len(keys), dtype=bool)
        same_label[found] = old_z[order][where[found]] == z[found]
        gone = ~np.isin(old_keys, keys)
        # a survivor whose partner in a cell was dropped lost that cell too
        orphaned_r, orphaned_c = old_r[~kept & (old_r >= 0)], old_c[~kept & (old_c >= 0)]
        touched_r = np.unique(np.concatenate([r[~same_label], old_r[kept][gone], orphaned_r, _new(old_rows, rows)]))
        touched_c = np.unique(np.concatenate([c[~same_label], old_c[kept][gone], orphaned_c, _new(old_cols, cols)]))
        targets = np.eye(len(self.classes_))[z] - self.class_prior_
        self.row_space_, self.col_space_, self.same_entities_ = rows, cols, same
        self._phi_rows = self._phi_cols = None
        prior = _Prior(None, None, self.feature_ridge_, U.shape, V.shape)
        order_r, ptr_r = als.csr_order(r, len(rows.names))
        order_c, ptr_c = als.csr_order(c, len(cols.names))
        lam = self.ridge_
        for _ in range(int(sweeps)):
            als.col_step(ptr_c, r[order_c], np.ascontiguousarray(targets[order_c]), U, A, V, B, prior.V, prior.B,
                         lam, lam, touched_c.astype(np.int64))  # fmt: skip
            als.row_step(ptr_r, c[order_r], np.ascontiguousarray(targets[order_r]), V, B, U, A, prior.U, prior.A,
                         lam, lam, touched_r.astype(np.int64))  # fmt: skip
        self._params = (U, A, V, B)
        self.row_factors_, self.row_bias_, self.col_factors_, self.col_bias_ = self._params
        self._train_cells = set(zip(r.tolist(), c.tolist(), strict=True))
        self._train_labels = (r, c, z)
        self.updates_ += 1
        self.touched_ = ([rows.names[i] for i in touched_r], [cols.names[j] for j in touched_c])
        self.removed_ = (_dropped(old_rows, rows), _dropped(old_cols, cols))
        return self

    # ------------------------------------------------------------------ active learning
    def untried_pairs(self) -> list[tuple[Hashable, Hashable]]:
        """Every (row, column) pair of known entities without an observation (no self-pairs)."""
        check_is_fitted(self, "classes_")
        return untried(self.row_space_, self.col_space_, self._train_cells, self.same_entities_)

    def suggest(
        self, n: int, candidates: Iterable[tuple[Hashable, Hashable]] | None = None, random_state: int | None = None
    ) -> list[tuple[Hashable, Hashable]]:
        """The ``n`` untried pairs to try next (see roar.learners.active.select)."""
        from roar.learners.active import suggest

        return suggest(self, n, candidates, random_state)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.string = True
        tags.non_deterministic = False
        return tags


def untried(rows: Space, cols: Space, tried: set[tuple[int, int]], same: bool) -> list[tuple[Hashable, Hashable]]:
    return [
        (a, b)
        for i, a in enumerate(rows.names)
        for j, b in enumerate(cols.names)
        if (i, j) not in tried and not (same and i == j)
    ]


def _moved(params: tuple[np.ndarray, np.ndarray], old: Space, new: Space) -> tuple[np.ndarray, np.ndarray]:
    """Factors and biases re-indexed to ``new``; a new entity starts at zero (the prior)."""
    factors, bias = params
    to = new.lookup(old.names)
    moved_f = np.zeros((len(new.names), *factors.shape[1:]))
    moved_b = np.zeros((len(new.names), bias.shape[1]))
    moved_f[to[to >= 0]], moved_b[to[to >= 0]] = factors[to >= 0], bias[to >= 0]
    return moved_f, moved_b


def _new(old: Space, new: Space) -> np.ndarray:
    """Indices in ``new`` of the entities ``old`` did not have."""
    return np.array([i for i, name in enumerate(new.names) if name not in old.index], dtype=np.int64)


def _dropped(old: Space, new: Space) -> list[Hashable]:
    return [name for name in old.names if name not in new.index]


def _feature_map(space: Space, side: dict, seed: int | None) -> np.ndarray | None:
    """Φ for every entity of ``space`` (zero rows for entities without features), or None."""
    if not side:
        return None
    known = [i for i, name in enumerate(space.names) if name in side]
    phi_known = nystroem_features(np.array([side[space.names[i]] for i in known]), random_state=seed or 0)
    phi = np.zeros((len(space.names), phi_known.shape[1]))
    phi[known] = phi_known
    return phi


class _Prior:
    """Prior means of the factors: zero, or a ridge regression on side features refitted every sweep.

    The regression step W = (ΦᵀΦ + ρI)⁻¹ ΦᵀU minimises λ‖U − ΦW‖² + ρλ‖W‖²
    exactly, so it keeps ALS a block-coordinate descent of one objective.
    """

    def __init__(self, phi_rows, phi_cols, rho: float, u_shape, v_shape) -> None:
        self.rho = rho
        self.phi_rows, self.phi_cols = phi_rows, phi_cols
        n_rows, d = u_shape
        n_cols, k, _ = v_shape
        self.U, self.A = np.zeros((n_rows, d)), np.zeros((n_rows, k))
        self.V, self.B = np.zeros((n_cols, k, d)), np.zeros((n_cols, k))
        self.solvers = {id(p): _ridge_solver(p, rho) for p in (phi_rows, phi_cols) if p is not None}

    def update(self, U, A, V, B) -> float:
        """Refit the regressions; returns Σ ρ‖W‖² (to be multiplied by λ)."""
        penalty = 0.0
        if self.phi_rows is not None:
            solve = self.solvers[id(self.phi_rows)]
            W = solve(np.hstack([U, A]))
            fitted = self.phi_rows @ W
            self.U, self.A = fitted[:, : U.shape[1]], fitted[:, U.shape[1] :]
            penalty += self.rho * float((W**2).sum())
        if self.phi_cols is not None:
            solve = self.solvers[id(self.phi_cols)]
            flat = np.hstack([V.reshape(len(V), -1), B])
            W = solve(flat)
            fitted = self.phi_cols @ W
            self.V = np.ascontiguousarray(fitted[:, : V[0].size].reshape(V.shape))
            self.B = np.ascontiguousarray(fitted[:, V[0].size :])
            penalty += self.rho * float((W**2).sum())
        return penalty

    def means(self):
        return self.U, self.A, self.V, self.B


def _ridge_solver(phi: np.ndarray, rho: float):
    """W ↦ (ΦᵀΦ + ρI)⁻¹ Φᵀ target, factorised once per fit."""
    factor = cho_factor(phi.T @ phi + rho * np.eye(phi.shape[1]))

    def solve(target: np.ndarray) -> np.ndarray:
        return cho_solve(factor, phi.T @ target)

    return solve


__all__ = ["BinaryScores", "RelationalFactorization"]
