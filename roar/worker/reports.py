"""Whom a one-sided source reported: per-entity odds for the cells of the columns only it observed.

A source that only ever reports one value (the web: what affords an action)
says nothing of the entities it left out -- but whom it reported does. When
it says one stirs in broccoli, spinach and zucchini and never a knife, a
courgette, which shares their categories, is likelier to be stirred in than
the column's flat share (:func:`roar.worker.evidence.value_shares`) says.

Under the positive-unlabelled assumption (a source reports the cells that
hold the value at one rate, whoever the entity; Elkan & Noto 2008), the odds
that a cell holds the value scale with how likely its entity was to be
reported. How far to trust that is measured, not assumed:

    logit P(v | o, c) = logit(share_v) + β · log(ρ(o, c) / ρ̄_c)

* ρ(o, c): :class:`~roar.learners.taxonomy.TaxonomyBackoff` fitted on
  "reported with v, or not" over every known entity × column, each cell's
  own report left out (exact leave-one-out); ρ̄_c the same without
  categories (the column's smoothed rate of reports, the cell left out
  too), so the ratio is what the categories add and β = 0 the flat share;
* β from a grid, by likelihood on the observed cells of the columns where
  sources disagreed -- the only cells whose truth is known both ways: each is
  predicted from the others' reports exactly as a one-sided cell is.
  β ≠ 0 only where a likelihood-ratio test against β = 0 rejects it at 5 %
  (a grid's best β always beats 0 a little by chance); ties and tables with
  no such cells keep β = 0: without evidence that the reports carry, the
  flat share stands.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import expit, logit

from roar.learners.taxonomy import TaxonomyBackoff

REPORTS_LIMIT = 200_000  # more entities × columns: the flat share (well under refit's cap: a served table, whose
# one-sided cells the database answers at the flat share, never gets per-entity odds)
BETAS = (0.0, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)  # how far the report odds carry; 0: the flat share
EPS = 1e-6
CHI2_95 = 3.841  # β ≠ 0 only where the likelihood ratio test rejects β = 0 at 5 % (one degree of freedom)


@dataclass
class _Value:
    """The report model of one claimed value."""

    model: TaxonomyBackoff
    column: TaxonomyBackoff  # the same without categories: the column's own smoothed rate of reports
    log_ratio: dict[tuple[Hashable, Hashable], float]  # log(ρ(o, c) / ρ̄_c), leave-one-out, for the entities fitted
    beta: float
    judged: int  # observed cells of disagreeing columns β was chosen on

    def ratios(self, X: np.ndarray) -> np.ndarray:
        out = np.zeros(len(X))
        unknown = []
        for i, cell in enumerate(X.tolist()):
            if tuple(cell) in self.log_ratio:
                out[i] = self.log_ratio[tuple(cell)]
            else:
                unknown.append(i)
        if unknown:  # an entity the fit never saw: its categories, nothing of its own to leave out
            rho = self.model.predict_proba(X[unknown])[:, _true(self.model)]
            rate = self.column.predict_proba(X[unknown])[:, _true(self.column)]
            out[unknown] = np.log(np.maximum(rho, EPS) / np.maximum(rate, EPS))
        return out


def _true(model: TaxonomyBackoff) -> int:
    return list(model.classes_).index(True)


@dataclass
class Reports:
    """Per claimed value, how its reports carry to the entities the source left out."""

    values: dict[Any, _Value]

    @classmethod
    def of(cls, entities: set[Hashable], X: np.ndarray, y: np.ndarray, claims: Mapping[Hashable, Any],
           shares: Mapping[Any, float], features: Mapping) -> Reports | None:  # fmt: skip
        """Fit on the observed cells ``X``, ``y``; None when no claimed value's reports vary."""
        rows = sorted(entities, key=str)
        by_column: dict[Hashable, set] = {}
        for c, v in zip(X[:, 1].tolist(), y.tolist(), strict=True):
            by_column.setdefault(c, set()).add(v)
        disagreeing = {c for c, values in by_column.items() if len(values) > 1}
        observed = {(r, c): v for (r, c), v in zip(X.tolist(), y.tolist(), strict=True)}
        fitted = {}
        for value in set(claims.values()):
            cols = sorted({c for c, v in claims.items() if v == value} | disagreeing, key=str)
            one = _fit_value(rows, cols, observed, value, disagreeing, shares.get(value, 0.5), features)
            if one is not None:
                fitted[value] = one
        return cls(fitted) if fitted else None

    def probability(self, X: np.ndarray, values: Sequence[Any], shares: np.ndarray) -> np.ndarray:
        """P(the claimed ``values[i]`` | cell ``X[i]``), from each cell's flat share."""
        out = np.clip(np.asarray(shares, dtype=np.float64), EPS, 1 - EPS)
        values = list(values)
        for value, fitted in self.values.items():
            at = np.array([i for i, v in enumerate(values) if v == value], dtype=np.int64)
            if len(at) and fitted.beta:
                out[at] = expit(logit(out[at]) + fitted.beta * fitted.ratios(X[at]))
        return out

    def summary(self) -> dict[str, Any]:
        """What a run's metrics show of it: β per value and the cells it was chosen on."""
        return {str(v): {"beta": f.beta, "judged_cells": f.judged} for v, f in self.values.items()}


def _fit_value(rows: list[Hashable], cols: list[Hashable], observed: Mapping[tuple[Hashable, Hashable], Any],
               value: Any, disagreeing: set[Hashable], share: float, features: Mapping) -> _Value | None:  # fmt: skip
    X = np.array([(r, c) for c in cols for r in rows], dtype=object)
    reported = np.array([observed.get((r, c), _ABSENT) == value for r, c in X.tolist()])
    if reported.all() or not reported.any():
        return None
    model = TaxonomyBackoff().fit(X, reported, row_features=features)
    column = TaxonomyBackoff(strength=model.strength_).fit(X, reported)
    rho = np.maximum(model.loo_proba(X, reported)[:, _true(model)], EPS)
    log_ratio = np.log(rho / np.maximum(column.loo_proba(X, reported)[:, _true(column)], EPS))
    judged = np.array([c in disagreeing and (r, c) in observed for r, c in X.tolist()])
    truth = np.array([observed[(r, c)] == value for r, c in X[judged].tolist()])
    base = logit(np.clip(share, EPS, 1 - EPS))

    def loglik(beta: float) -> float:
        p = np.clip(expit(base + beta * log_ratio[judged]), EPS, 1 - EPS)
        return float(np.sum(np.where(truth, np.log(p), np.log1p(-p))))

    scores = [loglik(b) for b in BETAS]
    best = int(np.argmax(scores))  # the first, the smaller β, on a tie
    beta = BETAS[best] if judged.any() and 2.0 * (scores[best] - scores[0]) > CHI2_95 else 0.0
    ratios = {(r, c): float(x) for (r, c), x in zip(X.tolist(), log_ratio.tolist(), strict=True)}
    return _Value(model, column, ratios, beta, int(judged.sum()))


_ABSENT = object()
