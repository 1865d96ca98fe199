"""Taxonomy back-off: a cell's value estimated from the entity's categories, most specific last.

Why a learner of its own: on a sparse knowledge base (the seed stores 96
affordance cells over 35 objects) the matrix learners have almost nothing to
factorise, and what does carry from one object to another is what the
taxonomy says -- a courgette is a zucchini, a squash, a vegetable, produce,
food. What a robotics researcher expects of "courgette, cut?" is the answer
its nearest categories give, as sure as their members agree, and the answer
of wider categories where the near ones are silent. That is hierarchical
shrinkage (McCallum, Rosenfeld, Mitchell & Ng 1998; Katz back-off in
language models): for a cell (o, c), with o's categories g_1 ⊇ g_2 ⊇ … ⊇ g_L
ordered from the widest to the narrowest,

    p_0 = (n_c + m·π) / (|n_c| + m)
    p_l = (n_{c, g_l} + m·p_{l−1}) / (|n_{c, g_l}| + m)

where n_c counts the values observed in column c, n_{c, g} those of the
members of g in column c, π is the table's value frequencies, and m is one
pseudo-count strength chosen by exact leave-one-out on the training cells
(removing a cell removes it from every level's counts). A category whose
members were never observed in c leaves p as it was; an entity without
categories gets the column's own smoothed frequencies.

The categories are read from the side features as memberships: a dimension
greater than zero means the entity belongs to that group (the worker's
category indicators, :func:`roar.worker.features.side_features`). A group's
width is how many featured entities belong to it, so the order needs no
depth from the taxonomy; a numeric feature every entity has positive is a
group of everyone, the widest level, and changes nothing but p_0's counts.
With features on both sides (a stack table: objects on both) the row side's
estimate within the column and the column side's within the row are
averaged.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from numbers import Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, _fit_context
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted

from roar.learners.pairs import FeatureMap, Space, check_features, check_labels, check_pairs

STRENGTHS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)  # m's grid, in pseudo-cells (ties go to the larger m)


@dataclass
class _Side:
    """Back-off over one side's categories, within the other side's entity (rows within a column, or back)."""

    chains: dict[Hashable, np.ndarray]  # entity → its groups, widest first
    keys: np.ndarray  # sorted (within-entity index × groups + group): where each count row sits
    counts: np.ndarray  # (len(keys), k) value counts of the group's members within that entity
    groups: int

    @classmethod
    def of(cls, features: dict[Hashable, np.ndarray], members: np.ndarray, within: np.ndarray,
           z: np.ndarray, k: int) -> _Side:  # fmt: skip
        """``members``: the entity each training cell is of on this side; ``within``: its index on the other."""
        names = list(features)
        matrix = np.array([features[n] for n in names]) > 0 if names else np.zeros((0, 0), dtype=bool)
        width = matrix.sum(axis=0)
        chains = {}
        for i, name in enumerate(names):
            dims = np.flatnonzero(matrix[i])
            chains[name] = dims[np.lexsort((dims, -width[dims]))]  # widest first; ties by dimension
        groups = matrix.shape[1]
        cells, dims = _expand([chains.get(e, _EMPTY) for e in members.tolist()])
        keys = within[cells] * max(groups, 1) + dims
        unique, inverse = np.unique(keys, return_inverse=True)
        counts = np.zeros((len(unique), k))
        np.add.at(counts, (inverse, z[cells]), 1.0)
        return cls(chains, unique, counts, groups)

    def padded(self, entities: list[Hashable]) -> np.ndarray:
        """(n, L) group ids per entity, widest first, −1 past its last."""
        rows = [self.chains.get(e, _EMPTY) for e in entities]
        out = np.full((len(rows), max((len(r) for r in rows), default=0)), -1, dtype=np.int64)
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return out

    def level_counts(self, within: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """(n, k) counts of group ``groups[i]`` within entity ``within[i]`` (zeros where none, or −1)."""
        out = np.zeros((len(within), self.counts.shape[1]))
        valid = (groups >= 0) & (within >= 0)
        keys = within[valid] * max(self.groups, 1) + groups[valid]
        at = np.searchsorted(self.keys, keys)
        found = (at < len(self.keys)) & (self.keys[np.minimum(at, len(self.keys) - 1)] == keys)
        rows = np.flatnonzero(valid)[found]
        out[rows] = self.counts[at[found]]
        return out


_EMPTY = np.zeros(0, dtype=np.int64)


def _expand(chains: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(cell index, group) for every group of every cell's entity."""
    lengths = np.array([len(c) for c in chains], dtype=np.int64)
    cells = np.repeat(np.arange(len(chains)), lengths)
    dims = np.concatenate(chains) if len(chains) else _EMPTY
    return cells, dims.astype(np.int64)


class TaxonomyBackoff(ClassifierMixin, BaseEstimator):
    """p(value | entity, column): the column's frequencies, refined category by category down the taxonomy.

    Parameters
    ----------
    strength : float or None, default=None
        m, each level's prior weight in pseudo-cells. None: chosen from
        :data:`STRENGTHS` by exact leave-one-out log loss on the training
        cells.

    Attributes
    ----------
    classes_ : ndarray of shape (k,)
        The categories seen in ``fit``.
    class_prior_ : ndarray of shape (k,)
        π, their frequencies among the observed cells.
    strength_ : float
        The m used.
    row_space_, col_space_ : Space
        The row and column entities seen in ``fit``.
    n_features_in_ : int
        Always 2: a pair (row entity, column entity).

    Examples
    --------
    >>> import numpy as np
    >>> from roar.learners.taxonomy import TaxonomyBackoff
    >>> food, tool = np.array([1.0, 1.0, 0.0]), np.array([1.0, 0.0, 1.0])  # [thing, food, tool]
    >>> kinds = {"carrot": food, "leek": food, "knife": tool, "spoon": tool, "courgette": food}
    >>> cells = np.array([("carrot", "cut"), ("leek", "cut"), ("knife", "cut"), ("spoon", "cut")], dtype=object)
    >>> model = TaxonomyBackoff().fit(cells, [True, True, False, False], row_features=kinds)
    >>> model.predict(np.array([("courgette", "cut")], dtype=object)).tolist()
    [True]
    """

    _parameter_constraints: ClassVar[dict] = {"strength": [Interval(Real, 0, None, closed="neither"), None]}

    def __init__(self, *, strength: float | None = None) -> None:
        self.strength = strength

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any, row_features: FeatureMap | None = None,
            col_features: FeatureMap | None = None) -> TaxonomyBackoff:  # fmt: skip
        """Count the observed values of every column, and of every category's members within it.

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            (row entity, column entity) of each observed cell.
        y : array-like of shape (n_cells,)
            The category of each cell.
        row_features, col_features : dict or None, default=None
            Entity → vector; a dimension > 0 is membership of that group.

        Returns
        -------
        self : TaxonomyBackoff
            The fitted estimator.
        """
        pairs = check_pairs(X)
        self.classes_, z, _ = check_labels(y, len(pairs))
        k = len(self.classes_)
        rows_f, cols_f = check_features(row_features, "row"), check_features(col_features, "column")
        self.row_space_, self.col_space_ = Space.of(pairs[:, 0]), Space.of(pairs[:, 1])
        r, c = self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])
        self.class_prior_ = np.bincount(z, minlength=k) / len(z)
        self.col_counts_, self.row_counts_ = np.zeros((len(self.col_space_.names), k)), np.zeros(
            (len(self.row_space_.names), k))  # fmt: skip
        np.add.at(self.col_counts_, (c, z), 1.0)
        np.add.at(self.row_counts_, (r, z), 1.0)
        self.by_row_ = _Side.of(rows_f, pairs[:, 0], c, z, k) if rows_f else None
        self.by_col_ = _Side.of(cols_f, pairs[:, 1], r, z, k) if cols_f else None
        self.n_features_in_ = 2
        if self.strength is not None:
            self.strength_ = float(self.strength)
        else:
            onehot = np.eye(k)[z]
            losses = [-np.log(np.maximum(self._proba(pairs, m, onehot)[np.arange(len(z)), z], 1e-12)).mean()
                      for m in STRENGTHS]  # fmt: skip
            best = min(losses)
            self.strength_ = max(m for m, loss in zip(STRENGTHS, losses, strict=True) if loss <= best + 1e-12)
        return self

    def _proba(self, pairs: np.ndarray, m: float, own: np.ndarray | None = None) -> np.ndarray:
        """The back-off estimate; ``own`` (one-hot per cell) is subtracted from every count: leave-one-out."""
        r, c = self.row_space_.lookup(pairs[:, 0]), self.col_space_.lookup(pairs[:, 1])
        prior: np.ndarray = self.class_prior_
        if own is not None:  # the table's frequencies without the cell, too
            n = float(self.col_counts_.sum())
            prior = (self.class_prior_ * n - own) / max(n - 1.0, 1.0)
        estimates = []
        for side, entities, within, base in ((self.by_row_, pairs[:, 0], c, self.col_counts_),
                                             (self.by_col_, pairs[:, 1], r, self.row_counts_)):  # fmt: skip
            if side is None:
                continue
            estimates.append(_back_off(side, entities.tolist(), within, base, prior, m, own))
        if not estimates:  # no categories on either side: the column's smoothed frequencies
            estimates.append(_back_off(None, [], c, self.col_counts_, prior, m, own))
        return np.mean(estimates, axis=0)

    def predict_proba(self, X: Any) -> np.ndarray:
        check_is_fitted(self, "classes_")
        return self._proba(check_pairs(X), self.strength_)

    def loo_proba(self, X: Any, y: Any) -> np.ndarray:
        """Each training cell's probabilities with that cell left out of every count (exact, no refit).

        Parameters
        ----------
        X : array-like of shape (n_cells, 2)
            Cells the model was fitted on.
        y : array-like of shape (n_cells,)
            Their values, as given to ``fit``.

        Returns
        -------
        proba : ndarray of shape (n_cells, n_classes)
        """
        check_is_fitted(self, "classes_")
        pairs = check_pairs(X)
        z = np.searchsorted(self.classes_, np.asarray(y))
        return self._proba(pairs, self.strength_, np.eye(len(self.classes_))[z])

    def decision_function(self, X: Any) -> np.ndarray:
        return np.log(self.predict_proba(X))

    def predict(self, X: Any) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def _back_off(side: _Side | None, entities: list[Hashable], within: np.ndarray, base: np.ndarray,
              prior: np.ndarray, m: float, own: np.ndarray | None) -> np.ndarray:  # fmt: skip
    """p_L of the module's recursion for each cell: ``base`` counts within its entity, then each group's."""
    n = len(within)
    counts = np.zeros((n, prior.shape[-1]))
    seen = within >= 0
    counts[seen] = base[within[seen]]
    if own is not None:
        counts -= own
    p = (counts + m * prior) / (counts.sum(axis=1, keepdims=True) + m)
    if side is None:
        return p
    chains = side.padded(entities)
    for level in range(chains.shape[1]):
        level_counts = side.level_counts(within, chains[:, level])
        if own is not None:
            level_counts -= own * (chains[:, level] >= 0)[:, None]
        total = level_counts.sum(axis=1, keepdims=True)
        p = np.where(total > 0, (level_counts + m * p) / (total + m), p)
    return p
