"""Which untried cells to observe next: uncertainty, spread over rows and columns.

Pure least-confidence sampling (section II-D of the Knowledge Propagation
paper) spends a batch on the few cells a young model is least sure of, which
tend to share one or two unfamiliar entities: the batch teaches little about
anything else, and on small data it loses to random selection. The batch is
chosen greedily instead by

    score(i, j) = (1 − p_max(i, j)) · γ^(picks of row i + picks of column j in this batch)
                  · (1 + 1 / (1 + n_i) + 1 / (1 + n_j)) ,

* 1 − p_max is the probability that the current prediction is wrong — with
  calibrated probabilities, the expected number of errors the observation
  removes from the cell itself;
* the coverage factor (n_i, n_j the observations of the row and the column
  entity) adds the cell's value to the rest of its row and column: the first
  observations of an entity inform all of its cells, the hundredth little;
* the discount γ = ½ per cell already picked in the same row or column keeps
  one batch from piling onto one entity (diversity across rows and columns).

Ties (a model with no opinion yet) are broken at random, so the strategy
degrades to random selection, never below it by construction of its worst case.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Iterable, Sequence
from typing import Any

import numpy as np

DISCOUNT = 0.5


def select(
    proba: np.ndarray,
    pool: Sequence[tuple[Hashable, Hashable]],
    n: int,
    observed: Iterable[tuple[Hashable, Hashable]],
    random_state: int | None = None,
) -> list[int]:
    """Indices into ``pool`` of the ``n`` cells to observe next (see the module docstring)."""
    if int(n) != n or n < 1:
        raise ValueError("n must be a positive integer")
    rng = np.random.default_rng(random_state)
    seen = list(observed)
    row_counts = Counter(r for r, _ in seen)
    col_counts = Counter(c for _, c in seen)
    rows = [r for r, _ in pool]
    cols = [c for _, c in pool]
    coverage = np.array(
        [1.0 + 1.0 / (1 + row_counts[r]) + 1.0 / (1 + col_counts[c]) for r, c in pool], dtype=np.float64
    )
    base = (1.0 - np.asarray(proba).max(axis=1)) * coverage + 1e-9 * rng.random(len(pool))
    chosen: list[int] = []
    available = np.ones(len(pool), dtype=bool)
    row_of = _codes(rows)
    col_of = _codes(cols)
    discount = np.ones(len(pool))
    for _ in range(min(int(n), len(pool))):
        score = np.where(available, base * discount, -np.inf)
        pick = int(np.argmax(score))
        chosen.append(pick)
        available[pick] = False
        discount[row_of == row_of[pick]] *= DISCOUNT
        discount[col_of == col_of[pick]] *= DISCOUNT
    return chosen


def _codes(entities: list[Hashable]) -> np.ndarray:
    index: dict[Hashable, int] = {}
    return np.array([index.setdefault(e, len(index)) for e in entities], dtype=np.int64)


def suggest(model: Any, n: int, candidates=None, random_state: int | None = None) -> list[tuple[Hashable, Hashable]]:
    """``select`` over a fitted relation learner's untried pairs (or ``candidates``)."""
    pool = model.untried_pairs() if candidates is None else [tuple(p) for p in candidates]
    if not pool:
        return []
    observed = [(model.row_space_.names[i], model.col_space_.names[j]) for i, j in model._train_cells]
    proba = model.predict_proba(np.array(pool, dtype=object))
    return [pool[i] for i in select(proba, pool, n, observed, random_state)]
