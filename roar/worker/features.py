"""Side features of objects: their numeric features and the categories they belong to, as one vector each.

Relation learners take entity side features (the factorisation's kernel
prior, Knowledge Propagation's side kernel, the feature SVC): this is what
lets knowledge of one object reach another, and an object with no
observation be predicted at all. Two sources:

* numeric features of ``roar.object_feature`` (mass, size ...), each divided
  by its largest magnitude (the learners standardise themselves; the division
  keeps values PostgreSQL accepts, up to 1.8e308, from overflowing in a mean
  or a variance); a missing one is the feature's mean;
* the object's categories and everything above them (``roar.object_category``
  and its closure ``roar.object_category_closure``: a courgette is a
  vegetable, food, a solid ...), one indicator per category, weighted by how
  specific the category is (its inverse document frequency among the objects:
  "physical entity", which every object is, weighs nothing).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Sequence

import numpy as np

MAX_CATEGORIES = 500  # category features at most, the most shared: 100,000 objects × 500 doubles is 0.4 GB


def side_features(
    numeric: Sequence[tuple[Hashable, str, float]], categories: Sequence[tuple[Hashable, str]] = ()
) -> dict[Hashable, np.ndarray]:
    """One vector per object that has a numeric feature or a category: [numbers..., category indicators...]."""
    objects = sorted({o for o, _, _ in numeric} | {o for o, _ in categories}, key=str)
    if not objects:
        return {}
    at = {o: i for i, o in enumerate(objects)}
    blocks = [_numeric_block(numeric, at), _category_block(categories, at)]
    matrix = np.hstack([b for b in blocks if b.shape[1]])
    return {obj: matrix[i] for i, obj in enumerate(objects)}


def _numeric_block(numeric: Sequence[tuple[Hashable, str, float]], at: dict[Hashable, int]) -> np.ndarray:
    features = sorted({f for _, f, _ in numeric})
    index = {f: j for j, f in enumerate(features)}
    matrix = np.full((len(at), len(features)), np.nan)
    for obj, feature, value in numeric:
        matrix[at[obj], index[feature]] = float(value)
    if not features:
        return matrix
    largest = np.nanmax(np.abs(matrix), axis=0)
    matrix /= np.where(largest > 0, largest, 1.0)
    return np.where(np.isnan(matrix), np.nanmean(matrix, axis=0), matrix)


def _category_block(categories: Sequence[tuple[Hashable, str]], at: dict[Hashable, int]) -> np.ndarray:
    """The category indicators, IDF-weighted, of the categories that can carry anything from one object to another.

    A category with one member links that object to none (its own leaf synset, or 3,000 categories a client
    invented for one knife), and one every object has says nothing: both are left out before the matrix is
    built, and past :data:`MAX_CATEGORIES` only the most shared are kept -- the width stays bounded whatever
    clients store, and so does every learner's memory (a dense objects × categories block, ALS's solves).
    """
    members = Counter(category for _, category in set(categories))  # an (object, category) stated twice: once
    shared = [c for c, n in members.items() if 2 <= n < len(at)]
    names = sorted(sorted(shared, key=lambda c: (-members[c], c))[:MAX_CATEGORIES])
    index = {c: j for j, c in enumerate(names)}
    matrix = np.zeros((len(at), len(names)))
    for obj, category in categories:
        if category in index:
            matrix[at[obj], index[category]] = 1.0
    if not names:
        return matrix
    weight = np.log((1.0 + len(at)) / (1.0 + matrix.sum(axis=0)))
    return matrix * weight
