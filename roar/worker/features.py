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

from collections.abc import Hashable, Sequence

import numpy as np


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
    names = sorted({c for _, c in categories})
    index = {c: j for j, c in enumerate(names)}
    matrix = np.zeros((len(at), len(names)))
    for obj, category in categories:
        matrix[at[obj], index[category]] = 1.0
    if not names:
        return matrix
    members = matrix.sum(axis=0)
    weight = np.log((1.0 + len(at)) / (1.0 + members))  # a category every object has carries nothing
    keep = weight > 0
    return matrix[:, keep] * weight[keep]
