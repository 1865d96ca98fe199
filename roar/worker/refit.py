"""One refit of a relation table: from its observed cells to predictions for every missing cell.

Pure data in, pure data out (no database code): a table kind
(:mod:`roar.worker.kinds`) reads the snapshot, calls one of the ``refit_*``
functions here, and writes what they return with the guarded writers of
:mod:`roar.db.predictions`.

Relation tables are matrices: ``roar.action_object`` as objects × (action,
role); ``roar.interaction`` per pair action as object × other object, and all
single-object actions together as object × action. Each matrix's learner is
chosen by :mod:`roar.worker.engine` (K-fold cross-validation of the
candidates of :mod:`roar.worker.candidates`, a calibrator per table); between
selections the chosen learner is refitted warm with its calibrator kept, and
a quarter more cells starts a selection on the worker's executor. Wide
tables (objects × features, watched tables) are :mod:`roar.worker.wide`'s.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from roar.db.factors import AffordanceFactors
from roar.learners.active import select as select_batch
from roar.worker import engine
from roar.worker.candidates import Cells
from roar.worker.engine import SelectedModel
from roar.worker.evidence import Selection

SEP = "\x1f"  # joins action and role into one column entity
SELECTION_SEED = 0  # fixes the cross-validation folds; recorded in every run's metrics
Cell = tuple[Hashable, Hashable]


@dataclass
class RefitResult:
    learner: str
    params: dict[str, Any]
    rows_trained: int
    metrics: dict[str, Any] = field(default_factory=dict)
    predictions: list[tuple] = field(default_factory=list)
    suggestions: list[tuple[dict, Any, float]] = field(default_factory=list)
    served: AffordanceFactors | None = None  # answers the cells not materialised (roar.action_object only)


@dataclass(frozen=True)
class Limits:
    cap: int = 1_000_000
    top_k: int = 50
    suggestions: int = 50
    hot_cells: int = 50_000  # above the cap: the cells of the most observed row entities that are materialised


@dataclass(frozen=True)
class Fitting:
    """What a refit runs with besides its data: the worker's executor for background selections, its stop."""

    executor: Executor | None = None
    stopping: engine.Stop | None = None


SUGGESTION_POOL = 20_000  # above the cap: untried cells drawn at random to choose the suggestions from


@dataclass
class MatrixFit:
    predictions: list[tuple[Hashable, Hashable, Any, float]]
    suggestions: list[tuple[Hashable, Hashable, Any, float]]
    metrics: dict[str, Any]
    model: SelectedModel | None
    served: SelectedModel | None = None

    @property
    def learner(self) -> str:
        return "constant" if self.model is None else self.model.name


def fit_relation_matrix(
    observed: Sequence[tuple[Hashable, Hashable, Any]],
    requested: Sequence[Cell],
    features: dict[Hashable, np.ndarray] | None,
    same_entities: bool,
    limits: Limits,
    previous: SelectedModel | None = None,
    servable: bool = False,
    categories: int = 2,
    fitting: Fitting = Fitting(),
    admit: Callable[[Hashable, Hashable], bool] | None = None,
    cold_start: bool = True,
    sources: Sequence[str] | None = None,
) -> MatrixFit:
    """Choose (or refit) the learner on observed cells; predict requested cells and the untried cross product.

    Confidence is the calibrated probability that the predicted category is
    right; an entity the model never saw gets the prior (never an error).
    When the cross product exceeds ``limits.cap`` and the table can be served
    from factors (``servable``), only the requested cells, the cells of the
    most observed rows (``limits.hot_cells``) and the suggestions are
    predicted here; the returned ``served`` model answers every other cell.
    ``categories`` is how many values a cell may take (a one-value table's
    confidence is the rule of succession over them); ``admit`` says which
    cells may be predicted at all (a role that takes tools: only tools). With
    ``cold_start`` an entity known only by its side features (categories,
    numbers) is a row too: a courgette nobody observed is predicted from what
    its categories earn. ``sources`` (one per observed cell) let the calibrator
    tell a column only a one-sided source observed (roar.worker.evidence).
    """
    if not observed:
        return MatrixFit([], [], {"observed": 0}, None)
    started = time.perf_counter()
    cells = _cells(observed, features, same_entities, sources)
    model, chosen = _chosen_model(cells, previous, categories, fitting)
    fit_seconds = time.perf_counter() - started
    known = list(features or ()) if cold_start else []
    rows, cols = _entities(observed, requested, same_entities, known)
    served = None
    if servable and len(rows) * len(cols) > limits.cap and len(model.classes_) == 2:
        served = model.serving(cells)
        wanted = _materialised_cells(observed, requested, cols, same_entities, limits)
        pool = [*wanted, *_untried_sample(observed, wanted, rows, cols, same_entities, SUGGESTION_POOL)]
    else:
        wanted = _cells_to_predict(observed, requested, same_entities, known)
        pool = wanted
    if admit is not None:
        wanted = [cell for cell in wanted if admit(*cell)]
        pool = [cell for cell in pool if admit(*cell)]
    predictions = _predict_cells(model, wanted)
    if served is None and len(wanted) > limits.cap:
        predictions = _top_k_per_row(predictions, limits.top_k, set(requested))
        pool = [(r, c) for r, c, _, _ in predictions]
    # every predicted cell is untried, the requested ones too: after the first refit every unobserved cell of
    # roar.action_object is a row (NULL or predicted), so excluding them would leave nothing to suggest
    suggestions = _suggestions(model, pool, cells, limits) if len(model.classes_) > 1 else []
    if served is not None:  # the suggested cells are materialised too
        have = {(r, c) for r, c, _, _ in predictions}
        predictions += [s for s in suggestions if (s[0], s[1]) not in have]
    metrics = {"observed": len(cells.y), "classes": len(model.classes_), **chosen,
               "fit_seconds": round(fit_seconds, 4)}  # fmt: skip
    if served is not None:
        metrics["served"] = {"learner": served.name, "materialised_cells": len(predictions),
                             "cells": len(rows) * len(cols)}  # fmt: skip
    return MatrixFit(predictions, suggestions, metrics, model, served)


def _cells(observed: Sequence[tuple[Hashable, Hashable, Any]], features: dict | None, same: bool,
           sources: Sequence[str] | None = None) -> Cells:  # fmt: skip
    X = np.array([(r, c) for r, c, _ in observed], dtype=object)
    y = np.array([v for _, _, v in observed], dtype=object)
    if len({type(v) for v in y}) == 1:
        y = np.array(y.tolist())
    rows_f = cols_f = None
    if features:
        # every entity with features, the observed and the ones known only by them (predicted from them)
        rows_f = dict(features)
        cols_f = rows_f if same else None
    return Cells(X, y, (rows_f, cols_f), same, None if sources is None else np.array(list(sources), dtype=object))


def _chosen_model(cells: Cells, previous: SelectedModel | None, categories: int,
                  fitting: Fitting) -> tuple[SelectedModel, dict[str, Any]]:  # fmt: skip
    """The model to predict with, and what to record about how it was chosen.

    A first fit (or new categories) selects now; a table grown by a quarter
    keeps refitting its current choice while the selection runs on the
    worker's executor, and adopts the result on the first refit after it
    finished (without an executor it selects at once).
    """
    classes = np.unique(cells.y)
    if previous is not None:
        finished = previous.finished_selection()
        if finished is not None and np.array_equal(finished.classes_, classes):
            adopted = engine.describe(Selection.ADOPTED, pending=previous.pending_reason)
            return finished.refit(cells), {**finished.report, "selection": adopted,
                                           "selection_code": Selection.ADOPTED.value}  # fmt: skip
    reason = engine.needs_selection(previous, len(cells.y), classes)
    text = None if reason is None else engine.selection_text(reason, previous, len(cells.y))
    if (
        previous is None
        or reason in (Selection.FIRST_FIT, Selection.CATEGORIES_CHANGED)
        or (reason is not None and fitting.executor is None)
    ):
        model = engine.select(cells, SELECTION_SEED, fitting.stopping, categories)
        return model, {**model.report, "selection": text, "selection_code": reason.value if reason else None}
    model = previous.refit(cells)
    # the last selection's table travels with every run, so the latest run always shows it
    reused = engine.selection_text(Selection.REUSED, model, len(cells.y))
    record = {**model.report, "selection": reused, "selection_code": Selection.REUSED.value}
    if reason is not None and fitting.executor is not None:
        model.start_selection(fitting.executor, cells, SELECTION_SEED, text or "", fitting.stopping)
        record["selection"] += f"; selecting again in the background: {text}"
        record["background"] = reason.value
    elif model.pending is not None:
        record["selection"] += "; a selection is running in the background"
        record["background"] = "running"
    return model, record


def _suggestions(model: SelectedModel, pool: list[Cell], cells: Cells, limits: Limits) -> list[tuple]:
    if not pool or limits.suggestions <= 0:
        return []
    proba = model.predict_proba(np.array(pool, dtype=object))
    picks = select_batch(proba, pool, min(limits.suggestions, len(pool)), cells.X.tolist(), SELECTION_SEED)
    labels = model.classes_[proba[picks].argmax(axis=1)]
    return [(*pool[i], _plain(v), float(proba[i].max())) for i, v in zip(picks, labels, strict=True)]


def _entities(observed, requested, same_entities, known=()) -> tuple[list[Hashable], list[Hashable]]:
    rows = sorted({r for r, _, _ in observed} | {r for r, _ in requested} | set(known), key=str)
    cols = sorted({c for _, c, _ in observed} | {c for _, c in requested}, key=str)
    if same_entities:
        rows = cols = sorted(set(rows) | set(cols), key=str)
    return rows, cols


def _materialised_cells(observed, requested, cols, same_entities, limits) -> list[Cell]:
    """Above the cap: the requested cells, then every untried cell of the most observed rows (hot_cells of them).

    ROAR does not log reads (a read on a standby cannot write), so the rows
    robots observe most stand for the rows they ask about most.
    """
    seen = {(r, c) for r, c, _ in observed}
    cells = list(dict.fromkeys((r, c) for r, c in requested if (r, c) not in seen))
    counts = Counter(r for r, _, _ in observed)
    hot_rows = [r for r, _ in counts.most_common(max(0, limits.hot_cells // max(1, len(cols))))]
    wanted = set(cells)
    for r in hot_rows:
        cells += [
            (r, c) for c in cols if (r, c) not in seen and (r, c) not in wanted and not (same_entities and r == c)
        ]
    return cells


def _untried_sample(observed, taken, rows, cols, same_entities, n: int) -> list[Cell]:
    """Up to ``n`` untried cells drawn at random (seeded) outside ``taken``: where suggestions are looked for."""
    rng = np.random.default_rng(SELECTION_SEED)
    excluded = {(r, c) for r, c, _ in observed} | set(taken)
    drawn = zip(rng.integers(0, len(rows), 2 * n).tolist(), rng.integers(0, len(cols), 2 * n).tolist(), strict=True)
    sample = dict.fromkeys((rows[i], cols[j]) for i, j in drawn)
    return [cell for cell in sample if cell not in excluded and not (same_entities and cell[0] == cell[1])][:n]


def _cells_to_predict(observed, requested, same_entities, known=()) -> list[Cell]:
    seen = {(r, c) for r, c, _ in observed}
    rows, cols = _entities(observed, requested, same_entities, known)
    cells = [(r, c) for r, c in requested if (r, c) not in seen]
    wanted = set(cells)
    for r in rows:
        for c in cols:
            if (same_entities and r == c) or (r, c) in seen or (r, c) in wanted:
                continue
            cells.append((r, c))
    return cells


def _predict_cells(model: SelectedModel, cells: list[Cell]) -> list[tuple[Hashable, Hashable, Any, float]]:
    out: list[tuple[Hashable, Hashable, Any, float]] = []
    for start in range(0, len(cells), 200_000):
        chunk = cells[start : start + 200_000]
        proba = model.predict_proba(np.array(chunk, dtype=object))
        labels = model.classes_[proba.argmax(axis=1)]
        out += [(r, c, _plain(v), float(p)) for (r, c), v, p in zip(chunk, labels, proba.max(axis=1), strict=True)]
    return out


def _top_k_per_row(predictions, k, keep) -> list[tuple]:
    by_row: dict[Hashable, list[tuple]] = {}
    for p in predictions:
        by_row.setdefault(p[0], []).append(p)
    kept = []
    for items in by_row.values():
        items.sort(key=lambda p: -p[3])
        kept += [p for i, p in enumerate(items) if i < k or (p[0], p[1]) in keep]
    return kept


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def params_of(model: SelectedModel | None) -> dict[str, Any]:
    """The chosen learners' hyper-parameters, with the values cross-validation picked (``*_`` attributes)."""
    if model is None or model.estimator is None:
        return {}
    estimators = [getattr(m, "model", m) for _, m in model.members] if model.members else [model.estimator]
    params: dict[str, Any] = {}
    for estimator in estimators:
        prefix = f"{type(estimator).__name__}." if len(estimators) > 1 else ""
        plain = {k: v for k, v in estimator.get_params().items() if isinstance(v, int | float | str | bool | None)}
        for fitted in ("ridge_", "feature_ridge_", "temperature_"):
            if hasattr(estimator, fitted):
                plain[fitted] = float(getattr(estimator, fitted))
        params.update({prefix + k: v for k, v in plain.items()})
    return params
