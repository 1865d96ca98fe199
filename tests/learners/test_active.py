"""Active selection: the least sure cell first, batches spread over rows and columns."""

from __future__ import annotations

import numpy as np
import pytest

from roar.learners.active import select


def test_the_least_sure_cell_comes_first_and_a_batch_spreads_out():
    pool = [(r, c) for r in "abcd" for c in "wxyz"]
    proba = np.tile([0.9, 0.1], (len(pool), 1))
    proba[pool.index(("b", "y"))] = [0.5, 0.5]
    picks = select(proba, pool, 4, observed=[], random_state=0)
    assert pool[picks[0]] == ("b", "y")
    rows, cols = {pool[i][0] for i in picks}, {pool[i][1] for i in picks}
    assert len(rows) == 4 and len(cols) == 4  # one per row and column while the others are as unsure
    assert len(set(picks)) == 4


def test_rarely_observed_entities_are_preferred_at_equal_uncertainty():
    pool = [("a", "x"), ("b", "x")]
    proba = np.array([[0.6, 0.4], [0.6, 0.4]])
    picks = select(proba, pool, 1, observed=[("a", "y"), ("a", "z")], random_state=0)
    assert pool[picks[0]] == ("b", "x")


def test_bad_batch_size():
    with pytest.raises(ValueError, match="positive"):
        select(np.ones((1, 1)), [("a", "b")], 0, [])
