"""Model selection for a relation matrix: K-fold cross-validation of the candidates, pure data in and out.

For the observed cells of one matrix every candidate of
:mod:`roar.worker.candidates` is fitted K times, each time predicting the
fold it did not see (folds fixed by a seed that is recorded with the run).
From those out-of-fold predictions:

* a :class:`~roar.learners.calibration.Calibrator` is fitted for each fold on
  the *other* folds' predictions and applied to it (cross-fitting), so the
  reported accuracy, log loss and calibration error are those of calibrated
  predictions on cells neither the learner nor its calibration saw; every
  held-out cell carries its evidence stratum (:mod:`roar.worker.evidence`),
  computed against that fold's training cells;
* the candidate with the lowest log loss wins: a proper scoring rule, and a
  steadier one than accuracy on a few hundred held-out cells;
* a stacked candidate, the log-linear pool p ∝ Π p_m^w_m of every pooled
  learner, with non-negative weights fitted on the out-of-fold predictions
  (cross-fitted as well; stacking as in Breiman 1996), competes like the others.

The winner is refitted on all cells and wrapped with the calibrator fitted on
all its out-of-fold predictions -- and, when the table has enough rows, on
the predictions of folds that hold whole rows out, which is what an object
nobody observed gets (:func:`_cold_start`). Selection costs K + 1 fits of
every candidate, so it is not repeated on every refit: the learning loop
refits the chosen learner (warm, hyper-parameters fixed) and selects again,
in the background on the worker's executor, when the observed cells have
grown by a quarter (:func:`needs_selection`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.optimize import minimize
from scipy.special import log_softmax, softmax

from roar.learners.baselines import MarginalFrequency
from roar.learners.calibration import Calibrator, calibration_report, reliability_bins
from roar.worker.candidates import Candidate, Cells, Entry, Plain, listed
from roar.worker.evidence import (
    Context,
    Evidence,
    Note,
    Selection,
    Why,
    describe,
    one_sided_sources,
)

TINY_TABLE = 12  # fewer observed cells: the smoothed marginals alone
SMALL_TABLE = 40  # fewer: cheap candidates only; below it every table is cross-validated leave-one-out
FEW_CELLS = 200  # fewer: 10 folds (the final model sees all cells; folds of 90 % are closer to it than of 80 %)
FOLDS = 5
RESELECT_GROWTH = 1.25  # select again once the observed cells have grown by a quarter
LARGE_TABLE = 200_000  # more observed cells: one held-out split, the factorisation against the marginals only
LARGE_HELD_OUT = 0.05  # the share of a large table's cells held out (10,000 at 200,000: plenty to compare two)
COLD_START_ROWS = 10  # fewer row entities: no folds that hold whole rows out
CALIBRATION_FOLDS = 20  # the winner's held-out predictions for its calibrator (see _refolded)
COLD_CHOICE_CELLS = 5_000  # more observed cells: the winner answers unobserved entities too (no extra folds)
CALIBRATION_CELLS = 200  # more observed cells: the selection's folds serve (measured: no gain at 5 % of 83 × 83)
LOG_FLOOR = 1e-9
log = logging.getLogger("roar.worker.engine")  # a selection can take minutes: a line per candidate says how far


def _progress(message: str, *args: Any, **fields: Any) -> None:
    log.info(message, *args, extra={"fields": fields})


class Interrupted(Exception):
    """The worker was told to stop; raised between folds and candidates."""


class Stop(Protocol):
    """What a selection polls to stop early: ``roar.shutdown.requested`` in the worker, or a ``threading.Event``."""

    def is_set(self) -> bool: ...


def _check(stopping: Stop | None) -> None:
    if stopping is not None and stopping.is_set():
        raise Interrupted("shutting down")


def fold_ids(n: int, folds: int, seed: int) -> np.ndarray:
    """A balanced random fold per cell, reproducible from the seed."""
    return np.random.default_rng(seed).permutation(n) % folds


def log_proba(model: Any, X: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """log p per category of ``classes`` (a category the model never saw gets the floor)."""
    out = np.full((len(X), len(classes)), np.log(LOG_FLOOR))
    if len(X) == 0:
        return out
    proba = model.predict_proba(X)
    where = np.searchsorted(classes, model.classes_)
    out[:, where] = np.log(np.clip(proba, LOG_FLOOR, 1.0))
    return out


# ------------------------------------------------------------------ pooled and cached members
def pool_weights(members: list[np.ndarray], z: np.ndarray) -> np.ndarray:
    """Non-negative w minimising the NLL of softmax(Σ w_m log p_m) (the weights' scale is the temperature)."""

    def nll(w: np.ndarray) -> float:
        mix = sum(wm * m for wm, m in zip(w, members, strict=True))
        return float(-log_softmax(mix, axis=1)[np.arange(len(z)), z].mean())

    result = minimize(nll, np.full(len(members), 1.0 / len(members)), bounds=[(0.0, 20.0)] * len(members))
    return result.x


class PooledModel:
    """softmax(Σ w_m log p_m) of fitted members: the stacked candidate."""

    def __init__(self, members: list[Any], weights: np.ndarray, classes: np.ndarray) -> None:
        self.members, self.weights, self.classes_ = members, weights, classes

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        mix = sum(w * log_proba(m, X, self.classes_) for w, m in zip(self.weights, self.members, strict=True))
        return softmax(mix, axis=1)


class CachedMember:
    """A pool member frozen between selections: its probabilities per pair, computed once."""

    CAPACITY = 2_000_000  # pairs remembered (about 100 bytes each); beyond, computed every time

    def __init__(self, model: Any) -> None:
        self.model, self.classes_ = model, model.classes_
        self.cache: dict[tuple, np.ndarray] = {}

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        keys = [tuple(x) for x in X.tolist()]
        missing = [i for i, key in enumerate(keys) if key not in self.cache]
        if len(self.cache) + len(missing) > self.CAPACITY:
            return self.model.predict_proba(X)
        if missing:
            self.cache.update(zip((keys[i] for i in missing), self.model.predict_proba(X[missing]), strict=True))
        return np.array([self.cache[key] for key in keys]).reshape(len(keys), len(self.classes_))


def succession(n: int, categories: int) -> float:
    """Laplace's rule of succession: after n observations of one value among k possible ones, (n + 1) / (n + k)."""
    return (n + 1) / (n + max(categories, 2))


# ------------------------------------------------------------------ the chosen model
@dataclass
class SelectedModel:
    """The chosen learner refitted on all cells, with its calibrator: what the worker keeps between refits."""

    name: str
    estimator: Any
    calibrator: Calibrator | None  # None: a one-value table (``constant`` is its confidence)
    classes_: np.ndarray
    selected_at: int  # observed cells at the last selection
    candidate: Candidate | None  # None for the pool (refitted through its members) and the constant
    members: list[tuple[Candidate, Any]] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)
    pending: Future | None = None  # a re-selection running in the background
    pending_reason: str = ""
    prior: MarginalFrequency | None = None  # answers cells of entities with neither observations nor features
    context: Context = field(default_factory=Context)
    calibrators: dict[str, Calibrator] = field(default_factory=dict)  # of the servable candidates
    served: SelectedModel | None = None  # the factorisation fitted beside a chosen learner that is not one
    constant: float | None = None  # one value observed: every cell gets it at this confidence
    cold: tuple[Candidate, Any] | None = None  # the learner for entities known only by features, when not the chosen

    def fitted_on(self, cells: Cells) -> SelectedModel:
        """Remember what the cells say of any other cell's evidence, and fit the prior for unknown entities."""
        self.context = Context.of(cells.X, cells.y, cells.features, cells.same_entities, cells.sources)
        self.prior = MarginalFrequency().fit(cells.X, cells.y)
        return self

    def raw(self, X: np.ndarray) -> tuple[np.ndarray, Ev]:
        """(uncalibrated probabilities, evidence): the learner where it knows the entities, else the prior."""
        X = np.asarray(X, dtype=object).reshape(-1, 2)
        strata, covariates = self.context.evidence(X)
        out = np.zeros((len(X), len(self.classes_)))
        known = strata != Evidence.UNSEEN
        featured = (strata == Evidence.UNSEEN_WITH_FEATURES) if self.cold is not None else np.zeros(len(X), bool)
        if (known & ~featured).any():
            out[known & ~featured] = np.exp(log_proba(self.estimator, X[known & ~featured], self.classes_))
        if featured.any() and self.cold is not None:
            out[featured] = np.exp(log_proba(self.cold[1], X[featured], self.classes_))
        if (~known).any() and self.prior is not None:
            out[~known] = np.exp(log_proba(self.prior, X[~known], self.classes_))
        return out, (strata, covariates)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Calibrated probabilities, columns in ``classes_`` order; every pair gets an answer."""
        if self.constant is not None:
            return np.full((len(X), 1), self.constant)
        proba, (strata, covariates) = self.raw(X)
        assert self.calibrator is not None
        out = self.calibrator.transform(proba, strata, covariates)
        mask, claimed = self.context.one_sided(np.asarray(X, dtype=object).reshape(-1, 2), self.classes_)
        out[mask] = claimed
        return out

    def start_selection(self, executor: Executor, cells: Cells, seed: int, reason: str,
                        stopping: Stop | None = None) -> None:  # fmt: skip
        """Run ``select`` on these cells on the worker's executor (one at a time per table)."""
        if self.pending is None:
            self.pending = executor.submit(select, cells, seed, stopping)
            self.pending_reason = reason

    def finished_selection(self) -> SelectedModel | None:
        """The background selection's result once it is done (None while it runs, when none was started,
        or when it failed: then the error is kept in ``report["background_error"]`` and the choice stays)."""
        if self.pending is None or not self.pending.done():
            return None
        future, self.pending = self.pending, None
        error = None if future.cancelled() else future.exception()
        if future.cancelled() or error is not None:
            self.report["background_error"] = "cancelled" if error is None else f"{type(error).__name__}: {error}"
            return None
        return future.result()

    def serving(self, cells: Cells) -> SelectedModel:
        """The factorisation that answers the cells the database does not materialise (a dot product per cell).

        The chosen learner itself when the database can evaluate it; else the
        pool's factorisation member, or the best servable candidate fitted on
        all cells, each with the calibrator fitted on its own out-of-fold scores.
        """
        if self.candidate is not None and self.candidate.servable:
            return self
        for candidate, member in self.members:
            if candidate.servable:
                return self._wrap(candidate, member, cells)
        if self.served is None:
            servable = [e.candidate for e in listed(Why.FULL, len(cells.y), 0, cells.has_features).entries
                        if e.candidate.servable]  # fmt: skip
            scores = self.report.get("candidates", {})
            best = min(servable, key=lambda c: scores.get(c.name, {}).get("log_loss", np.inf))
            self.served = self._wrap(best, best.fit(cells), cells)
        return self.served

    def _wrap(self, candidate: Candidate, model: Any, cells: Cells) -> SelectedModel:
        calibrator = self.calibrators.get(candidate.name, self.calibrator)
        return SelectedModel(candidate.name, model, calibrator, self.classes_, self.selected_at,
                             candidate).fitted_on(cells)  # fmt: skip

    def refit(self, cells: Cells) -> SelectedModel:
        """Refit the chosen learner (warm, its selected hyper-parameters fixed); the calibrator is kept.

        In a pool only the members that refit cheaply and warm (the
        factorisations, the marginals) are refitted; the others stay as the
        last selection fitted them, at most a quarter of the cells behind, and
        their predictions are cached: they cannot change until the next
        selection, and recomputing them made every refit of a table with
        features cost half a second.
        """
        if self.constant is not None:
            return self.fitted_on(cells)
        if self.candidate is None:  # the pool: its cached members were wrapped in CachedMember when it was built
            self.members = [(c, m if c.cached_in_pool else c.refit(m, cells)) for c, m in self.members]
            self.estimator.members = [m for _, m in self.members]
        else:
            self.estimator = self.candidate.refit(self.estimator, cells)
        if self.served is not None and self.served.candidate is not None:
            self.served.estimator = self.served.candidate.refit(self.served.estimator, cells)
            self.served.fitted_on(cells)
        if self.cold is not None:
            self.cold = (self.cold[0], self.cold[0].refit(self.cold[1], cells))
        return self.fitted_on(cells)


def needs_selection(previous: SelectedModel | None, n_cells: int, classes: np.ndarray) -> Selection | None:
    """Why the candidates must be evaluated again, or None when refitting the chosen one suffices."""
    if previous is None:
        return Selection.FIRST_FIT
    if not np.array_equal(previous.classes_, classes):
        return Selection.CATEGORIES_CHANGED
    if n_cells >= RESELECT_GROWTH * previous.selected_at:
        return Selection.GREW
    if n_cells < previous.selected_at / RESELECT_GROWTH:
        return Selection.SHRANK
    return None


def selection_text(reason: Selection, previous: SelectedModel | None, n_cells: int) -> str:
    before = previous.selected_at if previous is not None else 0
    return describe(reason, before=before, after=n_cells, growth=RESELECT_GROWTH)


# ------------------------------------------------------------------ selection
@dataclass
class _Scored:
    """A candidate's out-of-fold log probabilities and the figures they earn."""

    logp: np.ndarray
    row: dict[str, Any]


Ev = tuple[np.ndarray, np.ndarray]  # (strata, covariates) of cells: the evidence behind each


def _fold_evidence(cells: Cells, folds: np.ndarray) -> Ev:
    """Each held-out cell's evidence (stratum, covariates), against its fold's training cells."""
    strata = np.empty(len(folds), dtype=np.int64)
    covariates = np.empty((len(folds), 2))
    for f in np.unique(folds):
        test = folds == f
        train = cells.subset(~test)
        context = Context.of(train.X, train.y, cells.features, cells.same_entities, train.sources)
        strata[test], covariates[test] = context.evidence(cells.X[test])
    return strata, covariates


def _subset(evidence: Ev, mask: np.ndarray) -> Ev:
    return evidence[0][mask], evidence[1][mask]


def _out_of_fold(candidate: Candidate, cells: Cells, classes: np.ndarray, folds: np.ndarray,
                 stopping: Stop | None) -> np.ndarray:  # fmt: skip
    """log p of every cell from the model fitted without its fold; the prior where the fold knows the entity not."""
    oof = np.empty((len(folds), len(classes)))
    for f in np.unique(folds):
        _check(stopping)
        test = folds == f
        train = cells.subset(~test)
        model = SelectedModel(candidate.name, candidate.fit(train), None, classes, len(train.y), candidate)
        proba, _ = model.fitted_on(train).raw(cells.X[test])
        oof[test] = np.log(np.clip(proba, LOG_FLOOR, 1.0))
    return oof


def fixed_confidence(cells: Cells) -> dict[int, float]:
    """The strata held-out folds cannot judge, which the calibrator must not learn from: the cells of columns
    observed by one-sided sources only (they are answered from the value shares, roar.worker.evidence)."""
    if cells.sources is None or not one_sided_sources(cells.y, cells.sources):
        return {}
    return {int(Evidence.ONE_SIDED_SOURCE): 0.5}


def cross_fitted(logp: np.ndarray, z: np.ndarray, folds: np.ndarray, evidence: Ev,
                 fixed: dict[int, float] | None = None) -> np.ndarray:  # fmt: skip
    """Calibrated out-of-fold probabilities: each fold mapped by a Calibrator fitted on the others."""
    proba = np.exp(logp)
    out = np.empty_like(proba)
    for f in np.unique(folds):
        test = folds == f
        if (~test).sum() == 0:
            out[test] = proba[test]
            continue
        strata, covariates = _subset(evidence, ~test)
        calibrator = Calibrator().fit(proba[~test], z[~test], strata, covariates=covariates, fixed=fixed)
        out[test] = calibrator.transform(proba[test], *_subset(evidence, test))
    return out


def metrics_of(proba: np.ndarray, z: np.ndarray, strata: np.ndarray | None = None) -> dict[str, Any]:
    """Accuracy, log loss, ECE (with its bins, cells and noise floor) and mean confidence of held-out cells.

    Cells of columns only one-sided sources observed are left out (``unjudged_cells`` counts them): their
    held-out values are the one value by construction, so they would judge nothing but the source's bias.
    """
    judged = np.ones(len(z), dtype=bool) if strata is None else strata != Evidence.ONE_SIDED_SOURCE
    unjudged = int((~judged).sum())
    proba, z = proba[judged], z[judged]
    if not len(z):
        return {"accuracy": None, "log_loss": None, "ece": None, "held_out_cells": 0, "unjudged_cells": unjudged}
    top = proba.max(axis=1)
    right = proba.argmax(axis=1) == z
    report = calibration_report(top, right)
    return {
        "accuracy": round(float(right.mean()), 4),
        "log_loss": round(float(-np.log(np.clip(proba[np.arange(len(z)), z], LOG_FLOOR, 1.0)).mean()), 4),
        "ece": report["ece"],
        "ece_bins": report["bins"],
        "held_out_cells": report["cells"],
        "ece_noise_floor": report["noise_floor"],
        "ece_judgeable": report["judgeable"],
        "mean_confidence": round(float(top.mean()), 4),
        "unjudged_cells": unjudged,
    }


def _score(entry: Entry, cells: Cells, classes: np.ndarray, z: np.ndarray, folds: np.ndarray,
           evidence: Ev, stopping: Stop | None) -> tuple[_Scored | None, dict[str, Any]]:  # fmt: skip
    """(the out-of-fold scores, the candidate's row in the run's table); no scores when it could not fit."""
    started = time.perf_counter()
    try:
        logp = _out_of_fold(entry.candidate, cells, classes, folds, stopping)
    except ValueError as exc:
        return None, {"error": str(exc)}
    seconds = round(time.perf_counter() - started, 3)
    calibrated = cross_fitted(logp, z, folds, evidence, fixed_confidence(cells))
    scored = _Scored(logp, {**metrics_of(calibrated, z, evidence[0]), "cv_seconds": seconds})
    return scored, scored.row


def _pool(scored: dict[str, _Scored], pooled: list[str], z: np.ndarray, folds: np.ndarray,
          evidence: Ev, fixed: dict[int, float]) -> _Scored | None:  # fmt: skip
    """The log-linear pool of the pooled candidates, cross-fitted fold by fold."""
    if len(pooled) < 2:
        return None
    members = [scored[m].logp for m in pooled]
    mixed = np.empty_like(members[0])
    for f in np.unique(folds):
        test = folds == f
        w = pool_weights([m[~test] for m in members], z[~test])
        mixed[test] = sum(wm * m[test] for wm, m in zip(w, members, strict=True))
    logp = log_softmax(mixed, axis=1)
    calibrated = cross_fitted(logp, z, folds, evidence, fixed)
    return _Scored(logp, {**metrics_of(calibrated, z, evidence[0]), "members": list(pooled)})


def select(cells: Cells, seed: int = 0, stopping: Stop | None = None, categories: int = 2,
           entries: list[Entry] | None = None) -> SelectedModel:  # fmt: skip
    """Cross-validate the candidates on the observed cells; refit and calibrate the winner.

    ``categories`` is how many values the table's cells may take (the rule of
    succession of a one-value table needs it); ``entries`` replaces the
    candidate list (tests, benchmarks).
    """
    X, y = np.asarray(cells.X, dtype=object), cells.y
    cells = Cells(X, y, cells.features, cells.same_entities, cells.sources)
    classes = np.unique(np.asarray(y))
    z, n = np.searchsorted(classes, y), len(y)
    if len(classes) < 2:
        return _one_value(cells, classes, categories)
    why = Why.TINY if n < TINY_TABLE else Why.SMALL if n < SMALL_TABLE else Why.FULL
    if n >= LARGE_TABLE and entries is None:
        return _select_large(cells, classes, z, seed, stopping)
    entities = max(len(set(X[:, 0].tolist())), len(set(X[:, 1].tolist())))
    chosen_list = listed(why, n, entities, cells.has_features, seed)
    candidates = chosen_list.entries if entries is None else entries
    k_folds = n if why in (Why.TINY, Why.SMALL) else (10 if n < FEW_CELLS else FOLDS)
    folds = fold_ids(n, k_folds, seed)
    evidence = _fold_evidence(cells, folds)
    scored: dict[str, _Scored] = {}
    rows: dict[str, dict[str, Any]] = {}
    _progress("model selection: %d candidates, %d folds over %d cells", len(candidates), k_folds, n)
    for done, entry in enumerate(candidates, 1):
        _check(stopping)
        result, rows[entry.candidate.name] = _score(entry, cells, classes, z, folds, evidence, stopping)
        if result is not None:
            scored[entry.candidate.name] = result
        _progress("candidate %s cross-validated (%d of %d)", entry.candidate.name, done, len(candidates),
                  log_loss=rows[entry.candidate.name].get("log_loss"),
                  seconds=rows[entry.candidate.name].get("cv_seconds"))  # fmt: skip
    pool = _pool(scored, [e.candidate.name for e in candidates if e.pooled and e.candidate.name in scored], z,
                 folds, evidence, fixed_confidence(cells))  # fmt: skip
    if pool is not None:
        scored["stacked"], rows["stacked"] = pool, pool.row
    ranked = sorted(scored, key=lambda name: _loss(rows[name]))
    facts = {"tiny": TINY_TABLE, "small": SMALL_TABLE, "folds": k_folds, "count": len(candidates),
             "kp_cells": 0, "kp_entities": 0}  # fmt: skip
    report = _report(ranked, rows, why, chosen_list.notes if entries is None else [], facts)
    report["majority"] = _majority(z, folds, evidence[0])
    report["folds"] = {"scheme": f"{k_folds}-fold, random over observed cells", "k": k_folds, "seed": seed, "cells": n}
    return _final(cells, classes, z, ranked[0], scored, {e.candidate.name: e for e in candidates}, folds, evidence,
                  report, seed, stopping)  # fmt: skip


def _majority(z: np.ndarray, folds: np.ndarray, strata: np.ndarray) -> dict[str, Any]:
    """The plain baseline on the same judged held-out cells: always the training folds' most common value."""
    judged = strata != Evidence.ONE_SIDED_SOURCE
    right = np.zeros(len(z), dtype=bool)
    for f in np.unique(folds):
        test = folds == f
        train = z[~test]
        if len(train):
            right[test] = z[test] == np.bincount(train).argmax()
    cells = int(judged.sum())
    return {"accuracy": round(float(right[judged].mean()), 4) if cells else None, "held_out_cells": cells}


def _loss(row: dict[str, Any]) -> float:
    """A candidate's held-out log loss; infinite when none of its cells could be judged (or it failed)."""
    loss = row.get("log_loss")
    return float("inf") if loss is None else float(loss)


def _report(ranked: list[str], rows: dict[str, dict], why: Why, notes: list[Note], facts: dict) -> dict[str, Any]:
    from roar.worker.candidates import KP_ENTITY_LIMIT, KP_LIMIT

    facts = {**facts, "kp_cells": KP_LIMIT, "kp_entities": KP_ENTITY_LIMIT}
    chosen = ranked[0]
    why_text = f"lowest cross-validated log loss ({_loss(rows[chosen]):.3f}" + (
        f"; next {ranked[1]} {_loss(rows[ranked[1]]):.3f}" if len(ranked) > 1 else "") + ")"  # fmt: skip
    context = "; ".join([describe(why, **facts), *(describe(note, **facts) for note in notes)])
    return {"chosen": chosen, "reason": f"{why_text}; {context}", "reason_code": why.value,
            "notes": [note.value for note in notes], "candidates": rows}  # fmt: skip


def _fit_winner(
    cells: Cells,
    classes: np.ndarray,
    z: np.ndarray,
    chosen: str,
    scored: dict[str, _Scored],
    by_name: dict[str, Entry],
    report: dict[str, Any],
) -> tuple[SelectedModel, Callable[[Cells], Any]]:
    """The winner fitted on every cell, and how to fit it on a subset (for its calibration's folds)."""
    fit_on: Callable[[Cells], Any]
    if chosen == "stacked":
        names = report["candidates"]["stacked"]["members"]
        weights = pool_weights([scored[m].logp for m in names], z)
        keep = weights > 1e-3 * weights.sum()  # a member the pool does not use is not refitted every time
        names, weights = [m for m, k in zip(names, keep, strict=True) if k], weights[keep]
        members = [(by_name[m].candidate, by_name[m].candidate.fit(cells)) for m in names]
        members = [(c, CachedMember(m) if c.cached_in_pool else m) for c, m in members]
        estimator: Any = PooledModel([m for _, m in members], weights, classes)
        candidate: Candidate | None = None

        def fit_on(sub: Cells) -> Any:
            return PooledModel([by_name[m].candidate.fit(sub) for m in names], weights, classes)

        report["stacked"] = {"members": names, "weights": [round(float(w), 4) for w in weights]}
    else:
        candidate, members = by_name[chosen].candidate, []
        estimator, fit_on = candidate.fit(cells), candidate.fit
    selected = SelectedModel(chosen, estimator, None, classes, len(z), candidate, members, report).fitted_on(cells)
    return selected, fit_on


def _cold_learner(selected: SelectedModel, fit_on: Callable[[Cells], Any], cells: Cells, classes: np.ndarray,
                  by_name: dict[str, Entry], seed: int, stopping: Stop | None) -> _Held | None:  # fmt: skip
    """Which learner answers entities known only by their side features: the folds that hold whole rows out
    judge the winner and the feature learners on exactly those cells, and the best answers them.

    Random folds rank learners on cells whose entities are seen; a courgette nobody observed is another
    question, which the marginals (say) cannot answer at all. Returns the chosen route's held-out cells.
    """
    options: dict[str, Callable[[Cells], Any]] = {selected.name: fit_on}
    if cells.has_features and len(cells.y) <= COLD_CHOICE_CELLS:
        # the marginals too: the features may not carry, and then the other side's frequencies are the answer
        options.update({name: e.candidate.fit for name, e in by_name.items()
                        if e.candidate.uses_features or e.cold_fallback})  # fmt: skip
    fixed = fixed_confidence(cells)
    judged: dict[str, tuple[_Held, float, dict[str, Any]]] = {}
    for name, fit in options.items():
        held = _cold_start(fit, cells, classes, seed, stopping)
        if held is None:
            continue
        calibrated = cross_fitted(np.log(np.clip(held.proba, LOG_FLOOR, 1.0)), held.labels, held.folds, held.evidence,
                                  fixed)  # fmt: skip
        featured = held.evidence[0] == Evidence.UNSEEN_WITH_FEATURES
        row = metrics_of(calibrated[featured], held.labels[featured]) if featured.any() else {}
        judged[name] = (held, _loss(row) if featured.any() else float("inf"), row)
    if not judged:
        return None
    best = min(judged, key=lambda name: (judged[name][1], name != selected.name))  # a tie keeps the winner
    if best != selected.name and np.isfinite(judged[best][1]):
        candidate = by_name[best].candidate
        selected.cold = (candidate, candidate.fit(cells))
    else:
        best = selected.name
    selected.report["cold_start_learner"] = {"chosen": best,
                                             "candidates": {n: j[2] for n, j in judged.items()}}  # fmt: skip
    return judged[best][0]


def _final(cells: Cells, classes: np.ndarray, z: np.ndarray, chosen: str, scored: dict[str, _Scored],
           by_name: dict[str, Entry], folds: np.ndarray, evidence: Ev, report: dict[str, Any], seed: int,
           stopping: Stop | None) -> SelectedModel:  # fmt: skip
    """Fit the winner on every cell and calibrate it on its held-out predictions (and a cold start's)."""
    started = time.perf_counter()
    _progress("fitting %s, the selection's winner, on all %d cells, and calibrating it", chosen, len(z))
    selected, fit_on = _fit_winner(cells, classes, z, chosen, scored, by_name, report)
    cold = _cold_learner(selected, fit_on, cells, classes, by_name, seed, stopping)
    held = _calibration_cells(fit_on, cells, classes, z, np.exp(scored[chosen].logp), folds, evidence, seed,
                              stopping, cold)  # fmt: skip
    fixed = fixed_confidence(cells)
    selected.calibrator = Calibrator(seed=seed).fit(held.proba, held.labels, held.evidence[0],
                                                    covariates=held.evidence[1], fixed=fixed)  # fmt: skip
    selected.calibrators = {name: Calibrator(seed=seed).fit(np.exp(s.logp), z, evidence[0], covariates=evidence[1],
                                                            fixed=fixed)
                            for name, s in scored.items()
                            if name in by_name and by_name[name].candidate.servable}  # fmt: skip
    calibrated = cross_fitted(np.log(np.clip(held.proba, LOG_FLOOR, 1.0)), held.labels, held.folds, held.evidence,
                              fixed)  # fmt: skip
    if fixed and cells.sources is not None:
        context = selected.context
        shares = {str(v): round(q, 4) for v, q in context.shares.items()}
        reports = context.reports()
        report["one_sided_sources"] = {"sources": sorted(one_sided_sources(cells.y, cells.sources)),
                                       "columns": len(context.claims), "value_shares": shares,
                                       "reports": None if reports is None else reports.summary()}  # fmt: skip
    mine = slice(0, len(z))
    report["calibration"] = selected.calibrator.export()
    report["reliability"] = reliability_bins(calibrated[mine].max(axis=1), calibrated[mine].argmax(axis=1) == z)
    report["by_evidence"] = _by_evidence(calibrated, held.labels, held.evidence[0])
    if held.cold_start:
        report["cold_start"] = metrics_of(calibrated[len(z) :], held.labels[len(z) :], held.evidence[0][len(z) :])
    report["refit_seconds"] = round(time.perf_counter() - started, 3)
    return selected


@dataclass
class _Held:
    """The held-out predictions a calibrator is fitted on, with their labels, evidence and folds."""

    proba: np.ndarray
    labels: np.ndarray
    evidence: Ev
    folds: np.ndarray
    cold_start: bool = False


def _calibration_cells(fit_on: Callable[[Cells], Any], cells: Cells, classes: np.ndarray, z: np.ndarray,
                       proba: np.ndarray, folds: np.ndarray, evidence: Ev, seed: int,
                       stopping: Stop | None, cold: _Held | None) -> _Held:  # fmt: skip
    """The winner's held-out predictions over finer folds (small tables), and a cold start's beside them."""
    held = _Held(proba, z, evidence, folds)
    if int(folds.max()) + 1 < CALIBRATION_FOLDS and len(z) <= CALIBRATION_CELLS:
        refolds = fold_ids(len(z), CALIBRATION_FOLDS, seed + 2)
        held = _Held(_refolded(fit_on, cells, classes, refolds, stopping), z, _fold_evidence(cells, refolds), refolds)
    if cold is None:
        return held
    return _Held(np.vstack([held.proba, cold.proba]), np.concatenate([held.labels, cold.labels]),
                 (np.concatenate([held.evidence[0], cold.evidence[0]]),
                  np.concatenate([held.evidence[1], cold.evidence[1]])),
                 np.concatenate([held.folds, held.folds.max() + 1 + cold.folds]), cold_start=True)  # fmt: skip


def _refolded(fit_on: Callable[[Cells], Any], cells: Cells, classes: np.ndarray, folds: np.ndarray,
              stopping: Stop | None) -> np.ndarray:  # fmt: skip
    """The winner's held-out probabilities over finer folds: what its calibrator is fitted on.

    A fold's model sees (K − 1)/K of the cells, the final model all of them: at 2–10 % of a matrix observed a
    model of 80 % is markedly worse than one of 100 %, and a calibrator fitted on its predictions makes the
    final model's confidence too low (0.62 for an accuracy of 0.72 at 5 %). Twenty folds (95 %) shrink that
    gap to a quarter; the selection itself keeps its K folds (the gap is the same for every candidate).
    """
    out = np.empty((len(folds), len(classes)))
    for f in np.unique(folds):
        _check(stopping)
        test = folds == f
        train = cells.subset(~test)
        model = SelectedModel("calibration", fit_on(train), None, classes, len(train.y), None).fitted_on(train)
        out[test] = model.raw(cells.X[test])[0]
    return out


def _by_evidence(proba: np.ndarray, z: np.ndarray, strata: np.ndarray) -> dict[str, dict[str, float]]:
    """Held-out cells, accuracy and mean confidence per evidence stratum (what each kind of cell earns)."""
    out = {}
    for s in np.unique(strata).tolist():
        mask = strata == s
        right = proba[mask].argmax(axis=1) == z[mask]
        out[Evidence(s).name.lower()] = {
            "cells": int(mask.sum()),
            "accuracy": round(float(right.mean()), 4),
            "mean_confidence": round(float(proba[mask].max(axis=1).mean()), 4),
        }
    return out


def _cold_start(fit_on: Callable[[Cells], Any], cells: Cells, classes: np.ndarray, seed: int,
                stopping: Stop | None) -> _Held | None:  # fmt: skip
    """Held-out predictions of folds that hold whole rows out: what an object nobody observed gets.

    Random folds over cells almost never leave an entity without a training
    cell, so they cannot show how good the answer for a new object is (from
    its side features, or the other side's marginals). These folds do; their
    cells are mostly of the unseen strata.
    """
    rows = sorted(set(cells.X[:, 0].tolist()) | (set(cells.X[:, 1].tolist()) if cells.same_entities else set()),
                  key=str)  # fmt: skip
    if len(rows) < COLD_START_ROWS:
        return None
    group = dict(zip(rows, (np.random.default_rng(seed + 1).permutation(len(rows)) % FOLDS).tolist(), strict=True))
    g_row = np.array([group[r] for r in cells.X[:, 0].tolist()])
    # rows and columns the same objects (stacking): an object held out leaves every cell it is in, on either side
    g_col = np.array([group[c] for c in cells.X[:, 1].tolist()]) if cells.same_entities else np.full(len(g_row), -1)
    parts: list[_Held] = []
    for f in range(FOLDS):
        _check(stopping)
        test = (g_row == f) | (g_col == f)
        train = cells.subset(~test)
        if not train.y.size:
            continue
        try:
            model = SelectedModel("cold start", fit_on(train), None, classes, len(train.y), None).fitted_on(train)
        except ValueError:  # e.g. one category left in the training rows: no fold
            continue
        proba, evidence = model.raw(cells.X[test])
        parts.append(_Held(proba, np.searchsorted(classes, cells.y[test]), evidence, np.full(test.sum(), f)))
    if not parts:
        return None
    return _Held(np.vstack([p.proba for p in parts]), np.concatenate([p.labels for p in parts]),
                 (np.concatenate([p.evidence[0] for p in parts]), np.concatenate([p.evidence[1] for p in parts])),
                 np.concatenate([p.folds for p in parts]))  # fmt: skip


def _one_value(cells: Cells, classes: np.ndarray, categories: int) -> SelectedModel:
    n = len(cells.y)
    report: dict[str, Any] = {"chosen": "constant",
              "reason": describe(Why.ONE_VALUE, cells=n, categories=max(categories, 2)),
              "reason_code": Why.ONE_VALUE.value, "candidates": {}, "folds": None}  # fmt: skip
    model = SelectedModel("constant", None, None, classes, n, None, report=report, constant=succession(n, categories))
    return model.fitted_on(cells)


def _select_large(cells: Cells, classes: np.ndarray, z: np.ndarray, seed: int,
                  stopping: Stop | None) -> SelectedModel:  # fmt: skip
    """Above LARGE_TABLE cells: the factorisation against the marginals on one held-out split, then all cells.

    Five folds of every candidate would take an hour at 10⁶ cells; a held-out
    share of tens of thousands of cells tells two candidates apart just as
    surely. The held-out scores are split in two for the reported figures
    (each half calibrated on the other), and the final calibrator is fitted on
    all of them.
    """
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    held = rng.random(len(z)) < LARGE_HELD_OUT
    halves = rng.integers(0, 2, int(held.sum()))
    train = cells.subset(~held)
    evidence = Context.of(train.X, train.y, cells.features, cells.same_entities, train.sources).evidence(
        cells.X[held])  # fmt: skip
    entries = listed(Why.LARGE, len(z), 0, cells.has_features, seed).entries
    logp, rows, fitted = {}, {}, {}
    _progress("model selection: %d candidates on one held-out split of %d cells", len(entries), len(z))
    for done, entry in enumerate(entries, 1):
        _check(stopping)
        begun = time.perf_counter()
        name = entry.candidate.name
        model = SelectedModel(name, entry.candidate.fit(train), None, classes, len(train.y), entry.candidate)
        proba, _ = model.fitted_on(train).raw(cells.X[held])
        logp[name], fitted[name] = np.log(np.clip(proba, LOG_FLOOR, 1.0)), model.estimator
        rows[name] = {**metrics_of(cross_fitted(logp[name], z[held], halves, evidence, fixed_confidence(cells)),
                                   z[held], evidence[0]),
                      "cv_seconds": round(time.perf_counter() - begun, 3)}  # fmt: skip
        _progress("candidate %s scored on the held-out split (%d of %d)", name, done, len(entries),
                  log_loss=rows[name].get("log_loss"), seconds=rows[name]["cv_seconds"])  # fmt: skip
    chosen = min(rows, key=lambda name: _loss(rows[name]))
    winner = next(e.candidate for e in entries if e.candidate.name == chosen)
    estimator = winner.refit(fitted[chosen], cells)  # all cells, from the held-out fit (factors, λ)
    selected = SelectedModel(chosen, estimator, None, classes, len(z), winner).fitted_on(cells)
    fixed = fixed_confidence(cells)
    selected.calibrator = Calibrator(seed=seed).fit(np.exp(logp[chosen]), z[held], evidence[0],
                                                    covariates=evidence[1], fixed=fixed)  # fmt: skip
    selected.calibrators = {e.candidate.name: Calibrator(seed=seed).fit(np.exp(logp[e.candidate.name]), z[held],
                                                                         evidence[0], covariates=evidence[1],
                                                                         fixed=fixed)
                            for e in entries if e.candidate.servable}  # fmt: skip
    calibrated = selected.calibrator.transform(np.exp(logp[chosen]), *evidence)
    facts = {"large": LARGE_TABLE}
    selected.report = {
        "chosen": chosen, "reason_code": Why.LARGE.value, "notes": [], "candidates": rows,
        "reason": f"lowest held-out log loss ({_loss(rows[chosen]):.3f}); {describe(Why.LARGE, **facts)}",
        "folds": {"scheme": f"one held-out split ({LARGE_HELD_OUT:.0%} of the cells)", "k": 1, "seed": seed,
                  "cells": len(z)},
        "calibration": selected.calibrator.export(),
        "reliability": reliability_bins(calibrated.max(axis=1), calibrated.argmax(axis=1) == z[held]),
        "refit_seconds": round(time.perf_counter() - started, 3),
    }  # fmt: skip
    return selected


def one_candidate(name: str, make: Callable[[], Any], uses_features: bool = False) -> Entry:
    """An entry for a learner of one's own (tests, benchmarks): ``select(cells, entries=[...])``."""
    return Entry(Plain(name, make, uses_features), frozenset(Why))
