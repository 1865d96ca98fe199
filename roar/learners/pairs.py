"""Input checks and entity bookkeeping shared by the relation-matrix learners.

A relation learner is fitted on cells given as (row entity, column entity)
pairs with one category each, plus optional side features per entity. These
helpers validate that input once, the same way for every learner, and build
the entity index (rows and columns share one index when they are the same
objects, e.g. "stack u on b").
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

FeatureMap = Mapping[Hashable, Iterable[float]]


def check_pairs(X: Any) -> np.ndarray:
    pairs = np.empty((0, 2), dtype=object) if X is None else np.asarray(X, dtype=object)
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise ValueError("X must be an (n, 2) array-like of (row entity, column entity) pairs")
    for value in pairs.ravel():
        if value is None or (isinstance(value, float) and np.isnan(value)):
            raise ValueError("entity identifiers must not be None or NaN")
    return pairs


def check_labels(y: Any, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(classes, category index per cell, the labels as given); raises on missing or mixed labels."""
    labels = np.asarray(y, dtype=object).ravel()
    if n == 0:
        raise ValueError("cannot fit on an empty set of observations")
    if len(labels) != n:
        raise ValueError(f"X has {n} pairs but y has {len(labels)} labels")
    for value in labels:
        if value is None or (isinstance(value, float) and np.isnan(value)):
            raise ValueError("y must not contain None or NaN (leave unknown cells out of X)")
    values = np.asarray(labels.tolist()) if len({type(v) for v in labels}) == 1 else labels
    try:
        classes = np.unique(values)
    except TypeError as exc:
        raise ValueError("y mixes incomparable category types") from exc
    return classes, np.searchsorted(classes, values), labels


def check_features(mapping: FeatureMap | None, side: str) -> dict[Hashable, np.ndarray]:
    if mapping is None:
        return {}
    checked: dict[Hashable, np.ndarray] = {}
    width = None
    for entity, vector in mapping.items():
        v = np.asarray(list(vector) if not isinstance(vector, np.ndarray) else vector, dtype=np.float64)
        if v.ndim != 1:
            raise ValueError(f"{side} features of {entity!r} must be a 1-D vector")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{side} features of {entity!r} contain NaN or infinity")
        if width is not None and len(v) != width:
            raise ValueError(f"{side} feature vectors differ in length ({width} and {len(v)})")
        width = len(v)
        checked[entity] = v
    return checked


def ordered(entities: Iterable[Hashable]) -> list[Hashable]:
    unique = list(dict.fromkeys(entities))
    try:
        return sorted(unique)  # type: ignore[type-var]
    except TypeError:
        return unique


@dataclass
class Space:
    """An entity set (rows, columns, or both) and its index."""

    names: list[Hashable]
    index: dict[Hashable, int]

    @classmethod
    def of(cls, entities: Iterable[Hashable]) -> Space:
        names = ordered(entities)
        return cls(names, {n: i for i, n in enumerate(names)})

    def lookup(self, entities: Iterable[Hashable]) -> np.ndarray:
        """Index of each entity, −1 for one never seen in fit."""
        return np.array([self.index.get(e, -1) for e in entities], dtype=np.int64)


def entity_spaces(
    pairs: np.ndarray, rows_f: dict, cols_f: dict, same: str | bool
) -> tuple[bool, Space, Space, dict, dict]:
    """(same entities?, row space, column space, row features, column features)."""
    if same == "auto":
        same = bool(set(pairs[:, 0]) & set(pairs[:, 1]))
    if same:
        space = Space.of([*pairs[:, 0], *pairs[:, 1], *rows_f, *cols_f])
        side = {**cols_f, **rows_f}
        return True, space, space, side, side
    return False, Space.of([*pairs[:, 0], *rows_f]), Space.of([*pairs[:, 1], *cols_f]), rows_f, cols_f
