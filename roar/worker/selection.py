"""Model selection for a relation table: K-fold cross-validation of candidate learners, pure data in/out.

For the observed cells of one relation matrix every candidate is fitted K
times, each time predicting the fold it did not see (the folds are fixed by a
seed that is recorded with the run). From those out-of-fold predictions:

* a calibration map (roar.learners.calibration.ConfidenceMap) is fitted for
  each fold on the *other* folds' predictions and applied to it (cross-fitting),
  so the reported accuracy, log loss and expected calibration error are those
  of calibrated predictions on cells neither the learner nor its calibration saw;
* the candidate with the lowest log loss wins: a proper scoring rule, and a
  steadier one than accuracy on a few hundred held-out cells (a difference
  of one accuracy point is within its noise there);
* a stacked candidate, the log-linear pool p ∝ Π p_m^w_m of every learner
  but the marginals, with non-negative weights fitted on the out-of-fold
  predictions (cross-fitted as well; stacking as in Breiman 1996, a weight of
  zero drops a member), competes like the others.

The winner is refitted on all cells and wrapped with the calibration map
fitted on all its out-of-fold predictions (``SelectedModel``). Selection costs
K + 1 fits of every candidate, so it is not repeated on every refit: the
learning loop refits the chosen learner (warm-started, hyper-parameters
fixed) and selects again when the observed cells have grown by a quarter
since the last selection (``needs_selection``). That re-selection runs in a
background thread (``SelectedModel.start_selection``) while refits go on
with the current choice; the first refit after it finished adopts the new
choice. Only a table's first fit, or a change of its categories, waits for
a selection.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.special import log_softmax, softmax

from roar.learners.baselines import MarginalFrequency, PairFeatureSVC
from roar.learners.calibration import ConfidenceMap, expected_calibration_error, reliability_bins
from roar.learners.factorization import RelationalFactorization
from roar.learners.knowledge_propagation import KnowledgePropagation

FOLDS = 5
SMALL_TABLE = 40  # fewer observed cells: cheap candidates, 3 folds (5 folds of tens of cells are noise)
TINY_TABLE = 12  # fewer: no cross-validation at all, the smoothed marginals
RESELECT_GROWTH = 1.25  # select again once the observed cells have grown by a quarter
WARM_SWEEPS = 5  # ALS sweeps of a refit between selections: it starts next to the optimum, each sweep descends
KP_LIMIT = 20_000  # more observed cells: Knowledge Propagation is not cross-validated (minutes per fold)
KP_ENTITY_LIMIT = 4_000  # more rows or columns: its dense entity kernels would take gigabytes (n² doubles each)
LARGE_TABLE = 200_000  # more observed cells: one held-out split, the factorisation against the marginals only
LARGE_HELD_OUT = 0.05  # the share of a large table's cells held out (10,000 at 200,000: plenty to compare two)
SERVABLE = ("factorization", "factorization+features")  # what the database can evaluate per cell (a dot product)
LOG_FLOOR = 1e-9
_ONE_AT_A_TIME = threading.Lock()  # background selections of several tables queue up: two cores, not ten


def _in_background(fn: Callable[..., Any], *args: Any) -> Future:
    """Run ``fn`` in a daemon thread (a worker that is told to stop does not wait for a selection)."""
    future: Future = Future()

    def run() -> None:
        with _ONE_AT_A_TIME:
            try:
                future.set_result(fn(*args))
            except Exception as exc:  # reported through the future, to the refit that collects it
                future.set_exception(exc)

    threading.Thread(target=run, name="roar-selection", daemon=True).start()
    return future


@dataclass(frozen=True)
class Candidate:
    name: str
    make: Callable[[], Any]
    uses_features: bool


def relation_candidates(
    n_cells: int, has_features: bool, seed: int = 0, n_entities: int = 0
) -> tuple[list[Candidate], str]:
    """The candidates for a relation matrix of ``n_cells`` observed cells, and why these.

    ``n_entities`` is the larger of its numbers of rows and columns.
    """

    def rf(**kw):
        return lambda: RelationalFactorization(calibrate=False, random_state=seed, **kw)

    def kp():
        return KnowledgePropagation(calibrate=False, random_state=seed)

    if n_cells < SMALL_TABLE:
        cheap = [Candidate("marginal", MarginalFrequency, False), Candidate("factorization", rf(ridge=1.0), False)]
        if has_features:
            cheap.append(Candidate("feature SVC", PairFeatureSVC, True))
        return cheap, f"fewer than {SMALL_TABLE} observed cells: cheap candidates only, 3 folds"
    with_kp = n_cells <= KP_LIMIT and n_entities <= KP_ENTITY_LIMIT
    candidates = [Candidate("marginal", MarginalFrequency, False), Candidate("factorization", rf(), False)]
    if with_kp:
        candidates.append(Candidate("KP", kp, False))
    if has_features:
        candidates.append(Candidate("factorization+features", rf(), True))
        if with_kp:
            candidates.append(Candidate("KP+features", kp, True))
        candidates.append(Candidate("feature SVC", PairFeatureSVC, True))
    why = f'{len(candidates)} candidates and their log-linear pool ("stacked"), {FOLDS} folds'
    if n_cells > KP_LIMIT:
        why += f"; Knowledge Propagation left out above {KP_LIMIT} observed cells (its folds would take minutes)"
    elif not with_kp:
        why += f"; Knowledge Propagation left out above {KP_ENTITY_LIMIT} rows or columns (its kernels: n² each)"
    return candidates, why


def fold_ids(n: int, folds: int, seed: int) -> np.ndarray:
    """A balanced random fold per cell, reproducible from the seed."""
    return np.random.default_rng(seed).permutation(n) % folds


def log_proba(model: Any, X: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """log p per category of ``classes`` (a category the model never saw gets the floor)."""
    out = np.full((len(X), len(classes)), np.log(LOG_FLOOR))
    proba = model.predict_proba(X)
    where = np.searchsorted(classes, model.classes_)
    out[:, where] = np.log(np.clip(proba, LOG_FLOOR, 1.0))
    return out


Features = tuple[dict | None, dict | None]  # (row entity features, column entity features)


def _fit(candidate: Candidate, X, y, features: Features) -> Any:
    return _fit_again(candidate, candidate.make(), X, y, features)


def metrics_of(proba: np.ndarray, z: np.ndarray) -> dict[str, Any]:
    top = proba.max(axis=1)
    right = proba.argmax(axis=1) == z
    return {
        "accuracy": round(float(right.mean()), 4),
        "log_loss": round(float(-np.log(np.clip(proba[np.arange(len(z)), z], LOG_FLOOR, 1.0)).mean()), 4),
        "ece": round(expected_calibration_error(top, right), 4),
        "mean_confidence": round(float(top.mean()), 4),
    }


def cross_fitted(scores: np.ndarray, z: np.ndarray, folds: np.ndarray) -> np.ndarray:
    """Calibrated out-of-fold probabilities: each fold mapped by a ConfidenceMap fitted on the others."""
    proba = np.empty_like(scores)
    for f in np.unique(folds):
        test = folds == f
        proba[test] = ConfidenceMap.fit(scores[~test], z[~test])(scores[test])
    return proba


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
        keys = [tuple(p) for p in X.tolist()]
        missing = [i for i, key in enumerate(keys) if key not in self.cache]
        if len(self.cache) + len(missing) > self.CAPACITY:
            return self.model.predict_proba(X)
        if missing:
            self.cache.update(zip((keys[i] for i in missing), self.model.predict_proba(X[missing]), strict=True))
        return np.array([self.cache[key] for key in keys]).reshape(len(keys), len(self.classes_))


@dataclass
class SelectedModel:
    """The chosen learner refitted on all cells, with its calibration: what the worker keeps between refits."""

    name: str
    estimator: Any
    calibration: ConfidenceMap
    classes_: np.ndarray
    selected_at: int  # observed cells at the last selection
    candidate: Candidate | None  # None for the pool (refitted through its members)
    members: list[tuple[Candidate, Any]] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)
    pending: Future | None = None  # a re-selection running in the background
    pending_reason: str = ""
    prior: MarginalFrequency | None = None  # answers cells of entities with neither observations nor features
    known: tuple[set, set] = (set(), set())  # row / column entities with observations or features
    calibrations: dict[str, ConfidenceMap] = field(default_factory=dict)  # of the servable candidates
    served: SelectedModel | None = None  # the factorisation fitted beside a chosen learner that is not one

    def support(self, X: np.ndarray, y: np.ndarray, features: Features) -> SelectedModel:
        """Remember which entities the learner knows, and fit the prior for the others.

        A learner calibrated on cells of observed entities is overconfident on
        an entity it knows nothing about (its scores there are a prior, sharpened
        by a temperature fitted elsewhere); such a cell gets the smoothed
        marginals of the side that is known instead — the prior, at its own,
        honest confidence.
        """
        rows_f, cols_f = (set(f) if f else set() for f in features)
        self.known = (set(X[:, 0].tolist()) | rows_f, set(X[:, 1].tolist()) | cols_f)
        self.prior = MarginalFrequency().fit(X, y)
        return self

    def start_selection(self, X: np.ndarray, y: np.ndarray, features: Features, seed: int, reason: str) -> None:
        """Run ``select`` on these cells in the background thread (once at a time per table)."""
        if self.pending is None:
            self.pending = _in_background(select, X, y, features, seed)
            self.pending_reason = reason

    def finished_selection(self) -> SelectedModel | None:
        """The background selection's result once it is done (None while it runs, when none was started,
        or when it failed: then the error is kept in ``report["background_error"]`` and the choice stays)."""
        if self.pending is None or not self.pending.done():
            return None
        future, self.pending = self.pending, None
        if future.exception() is not None:
            self.report["background_error"] = f"{type(future.exception()).__name__}: {future.exception()}"
            return None
        return future.result()

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Calibrated probabilities, columns in ``classes_`` order; every pair gets an answer."""
        X = np.asarray(X, dtype=object).reshape(-1, 2)
        out = np.zeros((len(X), len(self.classes_)))
        rows, cols = self.known
        supported = np.array([r in rows and c in cols for r, c in X.tolist()], dtype=bool)
        if supported.any():
            out[supported] = self.calibration(log_proba(self.estimator, X[supported], self.classes_))
        if (~supported).any():
            out[~supported] = np.exp(log_proba(self.prior, X[~supported], self.classes_))
        return out

    def serving(self, X: np.ndarray, y: np.ndarray, features: Features) -> SelectedModel:
        """The factorisation that answers the cells the database does not materialise (a dot product per cell).

        The chosen learner itself when it is a factorisation; else the pool's
        factorisation member, or the best servable candidate fitted on all
        cells, each with the calibration fitted on its own out-of-fold scores.
        """
        if self.name in SERVABLE:
            return self
        for candidate, member in self.members:
            if candidate.name in SERVABLE and isinstance(member, RelationalFactorization):
                return self._wrap(candidate, member, X, y, features)
        if self.served is None:
            candidates, _ = relation_candidates(len(y), bool(features[0]) or bool(features[1]))
            servable = [c for c in candidates if c.name in SERVABLE]
            ranked = sorted(servable, key=lambda c: self.report.get("candidates", {}).get(c.name, {}).get("log_loss",
                            np.inf))  # fmt: skip
            self.served = self._wrap(ranked[0], _fit(ranked[0], X, y, features), X, y, features)
        return self.served

    def _wrap(self, candidate: Candidate, model: Any, X, y, features: Features) -> SelectedModel:
        calibration = self.calibrations.get(candidate.name, ConfidenceMap())
        return SelectedModel(candidate.name, model, calibration, self.classes_, self.selected_at, candidate).support(
            X, y, features
        )

    def refit(self, X: np.ndarray, y: np.ndarray, features: Features) -> SelectedModel:
        """Refit the chosen learner (warm, its selected hyper-parameters fixed); the calibration is kept.

        In a pool only the members that refit cheaply and warm (the factorisations,
        the marginals) are refitted; the others (Knowledge Propagation, the SVC)
        stay as the last selection fitted them, at most a quarter of the cells
        behind, and their predictions are cached: they cannot change until the
        next selection, and recomputing them made every refit of a table with
        features cost half a second.
        """
        if self.candidate is None:
            for position, (candidate, member) in enumerate(self.members):
                if isinstance(member, RelationalFactorization | MarginalFrequency):
                    member = _refit(candidate, member, X, y, features)
                elif not isinstance(member, CachedMember):
                    member = CachedMember(member)
                self.members[position] = (candidate, member)
            self.estimator.members = [m for _, m in self.members]
        else:
            self.estimator = _refit(self.candidate, self.estimator, X, y, features)
        if self.served is not None and self.served.candidate is not None:
            self.served.estimator = _refit(self.served.candidate, self.served.estimator, X, y, features)
            self.served.support(X, y, features)
        return self.support(X, y, features)


def _refit(candidate: Candidate, model: Any, X, y, features) -> Any:
    if isinstance(model, RelationalFactorization):
        if not candidate.uses_features:
            return model.refit_touched(X, y, sweeps=WARM_SWEEPS)  # the cost follows the change
        model.set_params(
            ridge=model.ridge_, feature_ridge=model.feature_ridge_, warm_start=True, max_sweeps=WARM_SWEEPS
        )
    elif isinstance(model, KnowledgePropagation):
        model.set_params(warm_start=True)
    else:
        model = candidate.make()
    return _fit_again(candidate, model, X, y, features)


def needs_selection(previous: Any, n_cells: int, classes: np.ndarray) -> str | None:
    """Why the candidates must be evaluated again, or None when refitting the chosen one suffices."""
    if not isinstance(previous, SelectedModel):
        return "first fit"
    if not np.array_equal(previous.classes_, classes):
        return "the categories changed"
    if n_cells >= RESELECT_GROWTH * previous.selected_at:
        return f"observed cells grew from {previous.selected_at} to {n_cells} (≥ {RESELECT_GROWTH:g}×)"
    if n_cells < previous.selected_at / RESELECT_GROWTH:
        return f"observed cells shrank from {previous.selected_at} to {n_cells}"
    return None


def select(
    X: np.ndarray,
    y: np.ndarray,
    features: Features = (None, None),
    seed: int = 0,
    candidates: list[Candidate] | None = None,
) -> SelectedModel:
    """Cross-validate the candidates on the observed cells (X pairs, y categories); refit and calibrate the winner.

    ``features`` = (row features, column features), each a map entity → vector or None.
    """
    X = np.asarray(X, dtype=object)
    classes = np.unique(np.asarray(y))
    z = np.searchsorted(classes, y)
    n = len(y)
    has_features = bool(features[0]) or bool(features[1])
    reason = None
    if candidates is None:
        entities = max(len(set(X[:, 0].tolist())), len(set(X[:, 1].tolist()))) if n else 0
        candidates, reason = relation_candidates(n, has_features, seed, entities)
    if n < TINY_TABLE:
        candidate = Candidate("marginal", MarginalFrequency, False)
        model = _fit(candidate, X, y, features)
        report: dict[str, Any] = {
            "chosen": "marginal",
            "reason": f"fewer than {TINY_TABLE} observed cells: no cross-validation, smoothed marginal frequencies",
            "candidates": {},
            "folds": None,
        }
        return SelectedModel("marginal", model, ConfidenceMap(), classes, n, candidate, report=report).support(
            X, y, features
        )
    if n >= LARGE_TABLE and candidates is None:
        return _select_large(X, y, z, classes, features, seed)
    k_folds = 3 if n < SMALL_TABLE else FOLDS
    folds = fold_ids(n, k_folds, seed)
    scores: dict[str, np.ndarray] = {}
    report_rows: dict[str, dict[str, Any]] = {}
    for candidate in candidates:
        started = time.perf_counter()
        oof = np.empty((n, len(classes)))
        try:
            for f in range(k_folds):
                test = folds == f
                model = _fit(candidate, X[~test], y[~test], features)
                oof[test] = log_proba(model, X[test], classes)
        except ValueError as exc:
            report_rows[candidate.name] = {"error": str(exc)}
            continue
        scores[candidate.name] = oof
        report_rows[candidate.name] = {
            **metrics_of(cross_fitted(oof, z, folds), z),
            "cv_seconds": round(time.perf_counter() - started, 3),
        }
    pooled = _pool_candidate(scores, report_rows, z, folds)
    ranked = sorted(scores, key=lambda name: report_rows[name]["log_loss"])
    chosen = ranked[0]
    why = (
        f"lowest cross-validated log loss ({report_rows[chosen]['log_loss']:.3f}"
        + (f"; next {ranked[1]} {report_rows[ranked[1]]['log_loss']:.3f}" if len(ranked) > 1 else "")
        + ")"
    )
    started = time.perf_counter()
    by_name = {c.name: c for c in candidates}
    if chosen == "stacked":
        weights = pool_weights([scores[m] for m in pooled], z)
        keep = weights > 1e-3 * weights.sum()  # a member the pool does not use is not refitted every time
        pooled, weights = [m for m, k in zip(pooled, keep, strict=True) if k], weights[keep]
        members = [(by_name[m], _fit(by_name[m], X, y, features)) for m in pooled]
        estimator = PooledModel([m for _, m in members], weights, classes)
        calibration = ConfidenceMap.fit(scores["stacked"], z)
        selected = SelectedModel(chosen, estimator, calibration, classes, n, None, members)
    else:
        estimator = _fit(by_name[chosen], X, y, features)
        calibration = ConfidenceMap.fit(scores[chosen], z)
        selected = SelectedModel(chosen, estimator, calibration, classes, n, by_name[chosen])
    selected.report = {
        "chosen": chosen,
        "reason": why if reason is None else f"{why}; {reason}",
        "candidates": report_rows,
        "folds": {"scheme": f"{k_folds}-fold, random over observed cells", "k": k_folds, "seed": seed, "cells": n},
        "calibration": calibration.as_dict(),
        "reliability": reliability_bins(*_top_and_right(cross_fitted(scores[chosen], z, folds), z)),
        "refit_seconds": round(time.perf_counter() - started, 3),
    }
    selected.support(X, y, features)
    selected.calibrations = {name: ConfidenceMap.fit(scores[name], z) for name in SERVABLE if name in scores}
    if chosen == "stacked":
        selected.report["stacked"] = {"members": list(pooled), "weights": [round(float(w), 4) for w in weights]}
    return selected


def _select_large(X, y, z, classes, features: Features, seed: int) -> SelectedModel:
    """Above LARGE_TABLE cells: the factorisation against the marginals on one held-out split, then all cells.

    Five folds of every candidate would take an hour at 10⁶ cells; a
    held-out share of tens of thousands of cells tells two candidates apart
    just as surely. The held-out scores are split in two for the reported
    figures (each half calibrated on the other), and the calibration of the
    final model is fitted on all of them.
    """
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    held = rng.random(len(z)) < LARGE_HELD_OUT
    halves = rng.integers(0, 2, int(held.sum()))
    has_features = bool(features[0]) or bool(features[1])
    rf = Candidate("factorization+features" if has_features else "factorization",
                   lambda: RelationalFactorization(calibrate=False, random_state=seed), has_features)  # fmt: skip
    candidates = [Candidate("marginal", MarginalFrequency, False), rf]
    scores, rows, fitted = {}, {}, {}
    for candidate in candidates:
        begun = time.perf_counter()
        model = _fit(candidate, X[~held], y[~held], features)
        scores[candidate.name] = log_proba(model, X[held], classes)
        fitted[candidate.name] = model
        rows[candidate.name] = {**metrics_of(cross_fitted(scores[candidate.name], z[held], halves), z[held]),
                                "cv_seconds": round(time.perf_counter() - begun, 3)}  # fmt: skip
    chosen = min(rows, key=lambda name: rows[name]["log_loss"])
    model = fitted[chosen]
    if isinstance(model, RelationalFactorization):  # all cells, from the held-out fit's factors and λ
        model.set_params(ridge=model.ridge_, feature_ridge=model.feature_ridge_, warm_start=True)
    winner = next(c for c in candidates if c.name == chosen)
    model = _fit_again(winner, model, X, y, features)
    calibration = ConfidenceMap.fit(scores[chosen], z[held])
    selected = SelectedModel(chosen, model, calibration, classes, len(z), winner)
    selected.calibrations = {name: ConfidenceMap.fit(scores[name], z[held]) for name in SERVABLE if name in scores}
    selected.report = {
        "chosen": chosen,
        "reason": f"lowest held-out log loss ({rows[chosen]['log_loss']:.3f}); above {LARGE_TABLE} observed cells "
                  "only the factorisation and the marginals, on one held-out split",
        "candidates": rows,
        "folds": {"scheme": f"one held-out split ({LARGE_HELD_OUT:.0%} of the cells)", "k": 1, "seed": seed,
                  "cells": len(z)},
        "calibration": calibration.as_dict(),
        "reliability": reliability_bins(*_top_and_right(calibration(scores[chosen]), z[held])),
        "refit_seconds": round(time.perf_counter() - started, 3),
    }  # fmt: skip
    return selected.support(X, y, features)


def _fit_again(candidate: Candidate, model: Any, X, y, features: Features) -> Any:
    if candidate.uses_features:
        return model.fit(X, y, row_features=features[0], col_features=features[1])
    return model.fit(X, y)


def _pool_candidate(scores, report_rows, z, folds) -> list[str]:
    """Add the log-linear pool of every learner but the marginals to ``scores``; returns its members."""
    best = [m for m in scores if m != "marginal"]
    if len(best) < 2:
        return []
    members = [scores[m] for m in best]
    pooled = np.empty_like(members[0])
    for f in np.unique(folds):
        test = folds == f
        w = pool_weights([m[~test] for m in members], z[~test])
        pooled[test] = sum(wm * m[test] for wm, m in zip(w, members, strict=True))
    scores["stacked"] = log_softmax(pooled, axis=1)
    report_rows["stacked"] = {**metrics_of(softmax(pooled, axis=1), z), "members": best}
    return best


def _top_and_right(proba: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return proba.max(axis=1), proba.argmax(axis=1) == z
