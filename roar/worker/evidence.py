"""What stands behind a predicted cell: the strata the calibrator tells apart, and the reasons a run records.

A cell is predicted from different evidence, and the same learner's 0.8 means
different things across it:

* ``ORDINARY``: both entities observed, the column observed with more than one value;
* ``UNANIMOUS_COLUMN``: every observed cell of the column has one value, in a
  table that has seen others. Cross-validation on such a column cannot see
  how rare its value is among the cells nobody observed; the calibrator
  learns that from the cells whose column was unanimous *in a fold's
  training data* -- a leave-out estimate, not a constant;
* ``ONE_SIDED_SOURCE``: every observation of the column comes from sources
  that, in this table, only ever report one value (web mining reports what
  affords an action, never what does not). Cross-validation cannot judge
  such a column at all -- its held-out cells are that value by construction
  -- so its answer is estimated across columns instead (:func:`value_shares`:
  how common that value is in the columns where some source said otherwise);
* ``UNSEEN_WITH_FEATURES``: an entity with no observation, predicted from its
  side features (numbers, categories);
* ``UNSEEN``: an entity with neither, answered by the known side's marginals.

The strata are computed the same way for a fold's held-out cells (relative
to that fold's training cells) and for the cells the final model predicts
(relative to all observed cells), so the calibration learnt in
cross-validation is the one that applies.

The reasons are enums: code branches and tests compare these, and only
:func:`describe` turns them into the sentences a run's metrics show.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from typing import Any

import numpy as np

from roar.worker.reports import REPORTS_LIMIT, Reports


class Evidence(IntEnum):
    ORDINARY = 0
    UNANIMOUS_COLUMN = 1
    ONE_SIDED_SOURCE = 2
    UNSEEN_WITH_FEATURES = 3
    UNSEEN = 4


@dataclass
class Context:
    """What the cells a model was fitted on say about any other cell's evidence."""

    rows: set[Hashable] = field(default_factory=set)
    cols: set[Hashable] = field(default_factory=set)
    featured_rows: set[Hashable] = field(default_factory=set)
    featured_cols: set[Hashable] = field(default_factory=set)
    column_values: dict[Hashable, set] = field(default_factory=dict)
    values: int = 0  # distinct values in the table
    row_counts: Counter = field(default_factory=Counter)  # observed cells per row entity
    col_counts: Counter = field(default_factory=Counter)  # per column entity (both sides counted: same entities)
    claims: dict[Hashable, Any] = field(default_factory=dict)  # one-sided column → the value its sources claim
    shares: dict[Any, float] = field(default_factory=dict)  # value → how common, where columns disagreed
    observed: tuple[np.ndarray, np.ndarray] | None = None  # (X, y): what Reports learns whom a source reports from
    row_features: Mapping | None = None  # what Reports reads categories from
    _reports: Reports | None = None
    _reports_fitted: bool = False  # Reports.of ran (its None, nothing varies, is an answer too)

    @classmethod
    def of(cls, X: np.ndarray, y: np.ndarray, features: tuple[Mapping | None, Mapping | None],
           same_entities: bool = False, sources: np.ndarray | None = None) -> Context:  # fmt: skip
        """The context of cells ``X`` with values ``y``; with ``same_entities`` an entity seen on either side
        counts as seen on both (the object below in one cell is the one released in another)."""
        column_values: dict[Hashable, set] = {}
        for c, v in zip(X[:, 1].tolist(), np.asarray(y).tolist(), strict=True):
            column_values.setdefault(c, set()).add(v)
        rows_f, cols_f = (set(f) if f else set() for f in features)
        rows, cols = set(X[:, 0].tolist()), set(X[:, 1].tolist())
        row_counts, col_counts = Counter(X[:, 0].tolist()), Counter(X[:, 1].tolist())
        if same_entities:
            rows = cols = rows | cols
            rows_f = cols_f = rows_f | cols_f
            row_counts = col_counts = row_counts + col_counts
        claims = one_sided_claims(X, y, sources) if sources is not None else {}
        shares = value_shares(X, y) if claims else {}
        return cls(rows, cols, rows_f, cols_f, column_values, len(set(np.asarray(y).tolist())), row_counts,
                   col_counts, claims, shares, (X, np.asarray(y)) if claims else None,
                   features[0] if not same_entities else None)  # fmt: skip

    def one_sided(self, X: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(which cells are of one-sided columns, their distribution over ``classes``): the claimed value at its
        share, the rest spread evenly over the other values."""
        mask = np.array([c in self.claims for c in X[:, 1].tolist()], dtype=bool) if len(X) else np.zeros(0, bool)
        proba = np.zeros((int(mask.sum()), len(classes)))
        index = {v: i for i, v in enumerate(classes.tolist())}
        shares = np.array([self.shares.get(self.claims[c], 0.5) for c in X[mask, 1].tolist()])
        reports = self.reports() if mask.any() else None
        if reports is not None:
            shares = reports.probability(X[mask], [self.claims[c] for c in X[mask, 1].tolist()], shares)
        for row, (c, share) in enumerate(zip(X[mask, 1].tolist(), shares.tolist(), strict=True)):
            value = self.claims[c]
            proba[row] = (1.0 - share) / max(len(classes) - 1, 1)
            proba[row, index[value]] = share
        return mask, proba

    def reports(self) -> Reports | None:
        """Whom the one-sided sources reported, fitted once (None: no categories, no claims, or too large)."""
        entities = self.rows | set(self.row_features or ())
        if not self._reports_fitted and self.row_features and self.observed is not None and self.claims and \
                len(entities) * len(self.cols) <= REPORTS_LIMIT:  # fmt: skip
            self._reports = Reports.of(entities, *self.observed, self.claims, self.shares, self.row_features)
            self._reports_fitted = True
        return self._reports

    def covariates(self, X: np.ndarray) -> np.ndarray:
        """How much stands behind each cell: log(1 + observed cells of its row), the same of its column.

        The calibrator conditions on them: a fold's held-out cell has lost one cell of its own row and column to
        the fold, a cell the final model predicts has not -- on a table of a few cells per row that difference
        is most of what the model knows of the cell.
        """
        rows = np.array([self.row_counts.get(r, 0) for r in X[:, 0].tolist()], dtype=np.float64)
        cols = np.array([self.col_counts.get(c, 0) for c in X[:, 1].tolist()], dtype=np.float64)
        return np.column_stack([np.log1p(rows), np.log1p(cols)]) if len(X) else np.zeros((0, 2))

    def known(self, row: Hashable, col: Hashable) -> bool:
        """Whether the learner can say anything of the cell (observations or features on both sides)."""
        return (row in self.rows or row in self.featured_rows) and (col in self.cols or col in self.featured_cols)

    def evidence(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(strata, covariates) of the cells: what the calibrator conditions on."""
        return self.strata(X), self.covariates(X)

    def column_stratum(self, c: Hashable) -> Evidence:
        """The stratum of a seen row's cell in column ``c``: what its column's observations say."""
        if self.values >= 2 and c in self.claims:
            return Evidence.ONE_SIDED_SOURCE
        if self.values >= 2 and len(self.column_values.get(c, ())) == 1:
            return Evidence.UNANIMOUS_COLUMN
        return Evidence.ORDINARY

    def strata(self, X: np.ndarray) -> np.ndarray:
        out = np.empty(len(X), dtype=np.int64)
        for i, (r, c) in enumerate(X.tolist()):
            if self.values >= 2 and c in self.claims:
                # whoever the row is, a one-sided source is all that speaks of this column
                out[i] = Evidence.ONE_SIDED_SOURCE
            elif r not in self.rows or c not in self.cols:
                out[i] = Evidence.UNSEEN_WITH_FEATURES if self.known(r, c) else Evidence.UNSEEN
            else:
                out[i] = self.column_stratum(c)
        return out


def one_sided_sources(y: np.ndarray, sources: np.ndarray) -> set[str]:
    """The sources that report one value only in this table (a source seen once is not judged one-sided)."""
    values: dict[str, set] = {}
    counts: Counter = Counter()
    for source, value in zip(sources.tolist(), np.asarray(y).tolist(), strict=True):
        values.setdefault(source, set()).add(value)
        counts[source] += 1
    return {s for s, v in values.items() if len(v) == 1 and counts[s] > 1 and s != "mixed"}


def one_sided_claims(X: np.ndarray, y: np.ndarray, sources: np.ndarray) -> dict[Hashable, Any]:
    """Column → its value, for the columns observed only by one-sided sources, all with that one value."""
    biased = one_sided_sources(y, sources)
    if not biased:
        return {}
    values: dict[Hashable, set] = {}
    foreign: set[Hashable] = set()
    for c, value, source in zip(X[:, 1].tolist(), np.asarray(y).tolist(), sources.tolist(), strict=True):
        values.setdefault(c, set()).add(value)
        if source not in biased:
            foreign.add(c)
    return {c: next(iter(v)) for c, v in values.items() if len(v) == 1 and c not in foreign}


def value_shares(X: np.ndarray, y: np.ndarray) -> dict[Any, float]:
    """How common each value is where a column was seen to take more than one: value → (cells + 1) / (n + k).

    What a cell of a one-sided column earns: a source that only ever reports one value cannot say how rare that
    value is, but the columns where some source said otherwise can (the rule of succession over their cells).
    """
    by_column: dict[Hashable, list] = {}
    for c, value in zip(X[:, 1].tolist(), np.asarray(y).tolist(), strict=True):
        by_column.setdefault(c, []).append(value)
    cells = [v for values in by_column.values() if len(set(values)) > 1 for v in values]
    kinds = sorted(set(np.asarray(y).tolist()), key=str)
    counts = Counter(cells)
    return {v: (counts[v] + 1) / (len(cells) + len(kinds)) for v in kinds}


class Why(StrEnum):
    """Why a table's candidates (and folds) are what they are."""

    ONE_VALUE = "one value"
    TINY = "tiny"
    SMALL = "small"
    FULL = "full"
    LARGE = "large"
    WIDE = "wide"
    WIDE_UNSCORED = "wide unscored"


class Note(StrEnum):
    """Footnotes to the candidate list."""

    KP_CELLS = "kp cells"
    KP_ENTITIES = "kp entities"


class Selection(StrEnum):
    """Why this refit selected again, or did not."""

    FIRST_FIT = "first fit"
    CATEGORIES_CHANGED = "categories changed"
    GREW = "grew"
    SHRANK = "shrank"
    REUSED = "reused"
    ADOPTED = "adopted"


TEMPLATES: dict[StrEnum, str] = {
    Why.ONE_VALUE: "one value observed ({cells} cells): each cell gets it, at the rule of succession's "
    "(n + 1) / (n + k) over the {categories} categories",
    Why.TINY: "fewer than {tiny} observed cells: the smoothed marginals, calibrated by leave-one-out",
    Why.SMALL: "fewer than {small} observed cells: cheap candidates only, {folds} folds",
    Why.FULL: '{count} candidates and their log-linear pool ("stacked"), {folds} folds',
    Why.LARGE: "above {large} observed cells only the factorisation and the marginals, on one held-out split",
    Why.WIDE: "best cross-validated score (categorical accuracy, numeric clipped R²), {folds} folds",
    Why.WIDE_UNSCORED: "{cells} observed cells or one candidate: no cross-validation",
    Note.KP_CELLS: "Knowledge Propagation left out above {kp_cells} observed cells (its folds would take minutes)",
    Note.KP_ENTITIES: "Knowledge Propagation left out above {kp_entities} rows or columns (its kernels: n² each)",
    Selection.FIRST_FIT: "first fit",
    Selection.CATEGORIES_CHANGED: "the categories changed",
    Selection.GREW: "observed cells grew from {before} to {after} (≥ {growth:g}×)",
    Selection.SHRANK: "observed cells shrank from {before} to {after}",
    Selection.REUSED: "reused the choice made on {before} observed cells",
    Selection.ADOPTED: "adopted the background selection ({pending})",
}


def describe(reason: StrEnum, **facts: Any) -> str:
    """The sentence a run's metrics show for ``reason``."""
    return TEMPLATES[reason].format(**facts)
