"""Wide tables (objects × features, a user's watched table): cross-validated imputation, calibrated.

A wide table is rows × columns with holes; some columns are categorical
(booleans, colours), some numeric. The candidates of :data:`CANDIDATES`
each fill every hole of a table; the engine's folds hide observed cells
from each, and the held-out cells score them (categorical accuracy, numeric
clipped R²: the best mean score wins). The winner's held-out cells then fit
two :class:`~roar.learners.calibration.Calibrator`\\ s, so that a stored
confidence is a promise with a meaning:

* a categorical cell: the probability that the value is right;
* a numeric cell: the probability that the value is within
  :data:`NUMERIC_TOLERANCE` standard deviations of the column of the truth.

Strata are those of relation matrices (:mod:`roar.worker.evidence`): a cell
of a column whose training cells all agree is told apart. Wide tables are
small, so this runs on every refit.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from roar.learners import KGHA, JointSVM, KnowledgePropagation
from roar.learners.calibration import Calibrator, calibration_report, mean_confidence_gap
from roar.worker import engine
from roar.worker.evidence import Evidence, Why, describe
from roar.worker.refit import SELECTION_SEED, Limits, RefitResult

NUMERIC_TOLERANCE = 0.25  # a numeric prediction is "right" within a quarter of the column's standard deviation
KNN_NEIGHBOURS = 5  # scikit-learn's KNNImputer default
Fill = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class WideTable:
    """Rows × columns with None for missing; ``categorical`` marks non-numeric columns."""

    row_keys: list[Any]
    columns: list[str]
    values: np.ndarray  # object array
    categorical: np.ndarray
    missing: np.ndarray  # cells to predict


@dataclass(frozen=True)
class WideCandidate:
    """A learner that fills a wide table's holes (value and confidence per cell), and which tables it suits."""

    name: str
    fill: Fill
    suits: Callable[[WideTable], bool]


@dataclass
class _Held:
    values: np.ndarray
    confidence: np.ndarray
    cells: np.ndarray  # (n, 2) row, column of each held-out cell, in the order above
    strata: np.ndarray


def refit_wide(table: WideTable, limits: Limits, seed: int = SELECTION_SEED,
               stopping: engine.Stop | None = None) -> RefitResult:  # fmt: skip
    """Choose the learner by K-fold cross-validation on observed cells, refit it on all, fill the missing cells."""
    observed = ~table.missing & _present(table.values)
    n_observed = int(observed.sum())
    result = RefitResult("constant", {}, n_observed)
    if n_observed == 0 or len(table.row_keys) < 2:
        return result
    table, scale = _scaled(table)
    candidates = [c for c in CANDIDATES if c.suits(table)]
    cells = np.argwhere(observed)
    k_folds = engine.FOLDS if len(cells) >= 50 else 3
    rows: dict[str, dict[str, Any]] = {}
    held: dict[str, _Held] = {}
    if len(cells) >= engine.TINY_TABLE and len(candidates) > 1:
        folds = engine.fold_ids(len(cells), k_folds, seed)
        for candidate in candidates:
            engine._check(stopping)
            try:
                held[candidate.name] = _held_out(candidate.fill, table, cells, folds, stopping)
            except ValueError as exc:
                rows[candidate.name] = {"error": str(exc)}
                continue
            rows[candidate.name] = _metrics(held[candidate.name], table, folds)
        scheme = {"scheme": f"{k_folds}-fold, random over observed cells", "k": k_folds, "seed": seed,
                  "cells": len(cells)}  # fmt: skip
        why, reason = Why.WIDE, describe(Why.WIDE, folds=k_folds)
    else:
        scheme, why, reason = None, Why.WIDE_UNSCORED, describe(Why.WIDE_UNSCORED, cells=len(cells))
    usable = {k: v["score"] for k, v in rows.items() if "score" in v}
    chosen = max(usable, key=lambda name: usable[name]) if usable else candidates[0].name
    fill = next(c.fill for c in candidates if c.name == chosen)
    filled, confidence = _fill_present(fill, table.values, table.categorical)
    calibrators = _calibrators(held.get(chosen), table)
    result.learner = chosen
    result.metrics = {"chosen": chosen, "reason": reason, "reason_code": why.value, "candidates": rows,
                      "folds": scheme, "calibration": {k: c.export() for k, c in calibrators.items()}}  # fmt: skip
    result.predictions = _predictions(table, observed, _unscaled(filled, scale), confidence, calibrators)
    ranked = sorted(result.predictions, key=lambda p: p[3])[: limits.suggestions]
    result.suggestions = [({"row": key, "column": col}, value, conf) for key, col, value, conf in ranked]
    return result


def _held_out(fill: Fill, table: WideTable, cells: np.ndarray, folds: np.ndarray,
              stopping: engine.Stop | None) -> _Held:  # fmt: skip
    values, confidence, order, strata = [], [], [], []
    for f in range(int(folds.max()) + 1):
        engine._check(stopping)
        held = cells[folds == f]
        masked = table.values.copy()
        masked[held[:, 0], held[:, 1]] = None
        filled, conf = _fill_present(fill, masked, table.categorical)
        values.append(filled[held[:, 0], held[:, 1]])
        confidence.append(np.asarray(conf[held[:, 0], held[:, 1]], dtype=np.float64))
        strata.append(_strata(masked, held[:, 1]))
        order.append(held)
    return _Held(np.concatenate(values), np.concatenate(confidence), np.concatenate(order), np.concatenate(strata))


def _fill_present(fill: Fill, values: np.ndarray, categorical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``fill`` on the columns that hold an observation; the others (a fold hid a column's only cell) stay empty:
    no learner can say anything of them, and none should be asked to."""
    keep = _present(values).any(axis=0)
    filled, confidence = values.copy(), np.full(values.shape, np.nan)
    if keep.any():
        part_filled, part_confidence = fill(values[:, keep], categorical[keep])
        filled[:, keep], confidence[:, keep] = part_filled, part_confidence
    return filled, confidence


def _strata(values: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Per cell of the given columns: UNANIMOUS_COLUMN when the column's other cells all hold one value."""
    unanimous = {j: len({str(v) for v in values[:, j] if v is not None}) == 1 for j in set(columns.tolist())}
    return np.array([Evidence.UNANIMOUS_COLUMN if unanimous[j] else Evidence.ORDINARY for j in columns.tolist()],
                    dtype=np.int64)  # fmt: skip


def _right(held: _Held, table: WideTable) -> np.ndarray:
    """Whether each held-out prediction is right: equal (categorical), within the tolerance (numeric)."""
    truth = table.values[held.cells[:, 0], held.cells[:, 1]]
    out = np.zeros(len(truth), dtype=bool)
    for n, (value, actual, j) in enumerate(zip(held.values, truth, held.cells[:, 1], strict=True)):
        if value is None or (isinstance(value, float) and np.isnan(value)):
            continue  # no answer (a column with no other observation): not right
        if table.categorical[j]:
            out[n] = value == actual
        else:
            out[n] = abs(float(value) - float(actual)) <= NUMERIC_TOLERANCE * _spread(table, j)
    return out


def _spread(table: WideTable, j: int) -> float:
    column = np.array([float(v) for v in table.values[:, j] if v is not None])
    return float(column.std()) or 1.0


def _metrics(held: _Held, table: WideTable, folds: np.ndarray) -> dict[str, Any]:
    """Score (accuracy; clipped R² for numbers), and of the cross-fitted confidence: accuracy, ECE, log loss."""
    scores = _held_out_scores(held, table)
    out: dict[str, Any] = {"score": round(float(np.mean(scores)), 4)}
    categorical = table.categorical[held.cells[:, 1]]
    if categorical.any():
        right = _right(held, table)[categorical]
        conf = _cross_fitted(held, right, categorical, folds)
        p = np.clip(conf, 1e-6, 1 - 1e-6)
        report = calibration_report(conf, right)
        out.update(accuracy=round(float(right.mean()), 4),
                   log_loss=round(float(-np.where(right, np.log(p), np.log1p(-p)).mean()), 4),
                   ece=report["ece"], ece_bins=report["bins"], held_out_cells=report["cells"],
                   ece_noise_floor=report["noise_floor"], ece_judgeable=report["judgeable"],
                   mean_confidence=round(float(conf.mean()), 4),
                   confidence_gap=round(mean_confidence_gap(conf, right), 4))  # fmt: skip
    return out


def _cross_fitted(held: _Held, right: np.ndarray, mask: np.ndarray, folds: np.ndarray) -> np.ndarray:
    """Calibrated held-out confidences, each fold's by a calibrator fitted on the others' cells."""
    order_folds = np.concatenate([np.full(int((folds == f).sum()), f) for f in range(int(folds.max()) + 1)])[mask]
    x = _logit(held.confidence[mask])
    strata = held.strata[mask]
    out = np.empty(len(x))
    for f in np.unique(order_folds):
        test = order_folds == f
        out[test] = Calibrator().fit_top(x[~test], right[~test], strata[~test]).top(x[test], strata[test])
    return out


def _logit(confidence: np.ndarray) -> np.ndarray:
    p = np.clip(np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=0.5), 1e-6, 1 - 1e-6)
    return np.log(p) - np.log1p(-p)


def _calibrators(held: _Held | None, table: WideTable) -> dict[str, Calibrator]:
    """The categorical and the numeric calibrator, fitted on the winner's held-out cells (none: not scored)."""
    if held is None:
        return {}
    right = _right(held, table)
    categorical = table.categorical[held.cells[:, 1]]
    out = {}
    for name, mask in (("categorical", categorical), ("numeric", ~categorical)):
        if mask.any():
            out[name] = Calibrator().fit_top(_logit(held.confidence[mask]), right[mask], held.strata[mask])
    return out


def _predictions(table: WideTable, observed: np.ndarray, filled: np.ndarray, confidence: np.ndarray,
                 calibrators: dict[str, Calibrator]) -> list[tuple]:  # fmt: skip
    targets = np.argwhere(table.missing | (~observed & ~_present(table.values)))
    known = table.values.copy()
    known[table.missing] = None
    out = []
    for i, j in targets:
        value = filled[i, j]
        if value is None or (isinstance(value, float) and np.isnan(value)):
            continue
        conf = confidence[i, j]
        conf = 0.5 if conf is None or not np.isfinite(conf) else float(np.clip(conf, 0.0, 1.0))
        calibrator = calibrators.get("categorical" if table.categorical[j] else "numeric")
        if calibrator is not None:
            conf = float(calibrator.top(_logit(np.array([conf])), _strata(known, np.array([j])))[0])
        out.append((table.row_keys[i], table.columns[j], _plain(value), conf))
    return out


def _held_out_scores(held: _Held, table: WideTable) -> list[float]:
    truth = table.values[held.cells[:, 0], held.cells[:, 1]]
    scores = []
    for value, actual, j in zip(held.values, truth, held.cells[:, 1], strict=True):
        if value is None or (isinstance(value, float) and np.isnan(value)):
            scores.append(0.0)  # no answer: a column the candidate could not fill scores nothing, and fails nothing
        elif table.categorical[j]:
            scores.append(float(value == actual))
        else:
            error = (float(value) - float(actual)) / _spread(table, j)
            scores.append(1.0 - min(error**2, 1.0))
    return scores


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


# ------------------------------------------------------------------ the candidates
def _kgha(values: np.ndarray, categorical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return KGHA(categorical=list(np.flatnonzero(categorical)), random_state=0).fit(values).complete()


def _design(values: np.ndarray, categorical: np.ndarray) -> np.ndarray:
    """Standardised numbers and one-hot categories, NaN where a cell is missing: what the neighbours compare."""
    blocks, observed = [], _present(values)
    for j in range(values.shape[1]):
        present = observed[:, j]
        if categorical[j]:
            levels = sorted({str(v) for v in values[present, j]})
            block = np.full((len(values), len(levels)), np.nan)
            for i in np.flatnonzero(present):
                block[i] = [float(str(values[i, j]) == level) for level in levels]
        else:
            column = np.array([float(v) if v is not None else np.nan for v in values[:, j]])
            std = np.nanstd(column) if present.any() else 1.0
            block = ((column - (np.nanmean(column) if present.any() else 0.0)) / (std or 1.0))[:, None]
        blocks.append(block)
    return np.hstack(blocks) if blocks else np.zeros((len(values), 0))


def _knn(values: np.ndarray, categorical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest rows (NaN-aware Euclidean) that observed the column: their majority (confidence: its share
    of the votes) or mean (confidence: 1 − their variance relative to the column's).

    Distances come in chunks of rows (scikit-learn's ``pairwise_distances_chunked``, as its KNNImputer does),
    so memory stays bounded by the chunk, not n × n.
    """
    from sklearn.metrics import pairwise_distances_chunked

    observed = _present(values)
    filled, confidence = values.copy(), np.full(values.shape, np.nan)

    def reduce(chunk: np.ndarray, start: int) -> np.ndarray:
        order = np.argsort(np.nan_to_num(chunk, nan=np.inf), axis=1, kind="stable")
        for local in range(len(chunk)):
            i = start + local
            holes = np.flatnonzero(~observed[i])
            ranked = order[local][order[local] != i]
            for j in holes:
                donors = ranked[observed[ranked, j]][:KNN_NEIGHBOURS]
                if len(donors):
                    filled[i, j], confidence[i, j] = _vote(values, observed, categorical, donors, int(j))
        return np.zeros(len(chunk))

    design = _design(values, categorical)
    for _ in pairwise_distances_chunked(design, metric="nan_euclidean", reduce_func=reduce, working_memory=32):
        pass
    return filled, confidence


def _vote(values, observed, categorical, donors: np.ndarray, j: int) -> tuple[Any, float]:
    if categorical[j]:
        votes = Counter(str(values[d, j]) for d in donors)
        label, count = votes.most_common(1)[0]
        return next(values[d, j] for d in donors if str(values[d, j]) == label), count / len(donors)
    neighbours = np.array([float(values[d, j]) for d in donors])
    column = np.array([float(v) for v in values[observed[:, j], j]])
    return float(neighbours.mean()), float(np.clip(1.0 - neighbours.var() / (column.var() or 1.0), 0.0, 1.0))


def _kp(values: np.ndarray, categorical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knowledge Propagation over (row, column) → value; each cell's answer among its column's own values."""
    pairs, labels = [], []
    for i, j in np.argwhere(_present(values)):
        pairs.append((i, j))
        labels.append(str(values[i, j]) if not isinstance(values[i, j], bool) else values[i, j])
    if len(set(map(type, labels))) > 1:
        labels = [str(v) for v in labels]
    model = KnowledgePropagation(random_state=0, same_entities=False).fit(np.array(pairs, dtype=object), labels)
    holes = [(i, j) for i, j in np.argwhere(~_present(values))]
    filled, confidence = values.copy(), np.full(values.shape, np.nan)
    known = [(i, j) for i, j in holes if i in model.row_space_.index and j in model.col_space_.index]
    if known:
        proba = model.predict_proba(np.array(known, dtype=object))
        names = [str(c) for c in model.classes_]
        for (i, j), p in zip(known, proba, strict=True):
            # one model for every column: only the values seen in this column are its answers, so the
            # probabilities are renormalised over them (a boolean cell is not 24 % "true" among colours)
            original = {str(v): v for v in values[:, j] if v is not None}
            share = np.where([name in original for name in names], p, 0.0)
            if share.sum() <= 0:
                continue
            share /= share.sum()
            best = int(share.argmax())
            filled[i, j], confidence[i, j] = original[names[best]], float(share[best])
    return filled, confidence


def _booleans(values: np.ndarray, categorical: np.ndarray) -> list[int]:
    return [int(j) for j in np.flatnonzero(categorical) if _is_boolean_column(values[:, j])]


def _is_boolean_column(column) -> bool:
    present = {v for v in column if v is not None}
    return bool(present) and present <= {True, False}


def _joint_svm(values: np.ndarray, categorical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boolean columns from the numeric ones by Joint SVM (one model for all of them); the rest by KGHA."""
    booleans = _booleans(values, categorical)
    filled, confidence = _kgha(values, categorical)
    numeric = [j for j in range(values.shape[1]) if not categorical[j]]
    X = np.array(
        [[np.nan if values[i, j] is None else float(values[i, j]) for j in numeric] for i in range(len(values))]
    )
    X = np.where(np.isnan(X), np.nanmean(X, axis=0), X)
    X = (X - X.mean(0)) / np.where(X.std(0) > 0, X.std(0), 1.0)
    Y = np.array(
        [[np.nan if values[i, j] is None else float(bool(values[i, j])) for j in booleans] for i in range(len(values))]
    )
    trainable = ~np.isnan(Y).all(axis=1)
    if trainable.sum() < 4:
        raise ValueError("too few rows with boolean observations for JointSVM")
    model = JointSVM(random_state=0).fit(X[trainable], Y[trainable])
    proba, predicted = model.predict_proba(X), model.predict(X)
    for t, j in enumerate(booleans):
        for i in np.flatnonzero(np.isnan(Y[:, t])):
            filled[i, j] = bool(predicted[i, t])
            confidence[i, j] = float(max(proba[i, t], 1 - proba[i, t]))
    return filled, confidence


CANDIDATES: tuple[WideCandidate, ...] = (
    WideCandidate("KGHA", _kgha, lambda table: True),
    WideCandidate("KNN imputation", _knn, lambda table: True),
    WideCandidate("KnowledgePropagation", _kp, lambda table: bool(table.categorical.all())),
    WideCandidate("JointSVM+KGHA", _joint_svm, lambda table: bool(table.categorical.any())
                  and bool((~table.categorical).any()) and bool(_booleans(table.values, table.categorical))),
)  # fmt: skip
"""The wide-table learners, in the order a run lists them: a new one is one entry here."""


def _present(values: np.ndarray) -> np.ndarray:
    """Which cells of an object array hold a value (a boolean array of the same shape, also when empty)."""
    return np.array([[v is not None for v in row] for row in values], dtype=bool).reshape(values.shape)


def _scaled(table: WideTable) -> tuple[WideTable, np.ndarray]:
    """The table with each numeric column divided by its largest magnitude, and those divisors.

    Every candidate standardises, and scores are scale-free, so this changes
    no answer; it keeps values PostgreSQL accepts (up to 1.8e308) from
    overflowing to infinity in a variance or a kernel and filling NaN.
    """
    scale = np.ones(len(table.columns))
    values = table.values.copy()
    for j in np.flatnonzero(~table.categorical):
        present = [v for v in values[:, j] if v is not None]
        largest = max((abs(float(v)) for v in present), default=0.0)
        if largest > 0:
            scale[j] = largest
            values[:, j] = [None if v is None else float(v) / largest for v in values[:, j]]
    return WideTable(table.row_keys, table.columns, values, table.categorical, table.missing), scale


def _unscaled(values: np.ndarray, scale: np.ndarray) -> np.ndarray:
    restored = values.copy()
    for j in np.flatnonzero(scale != 1.0):
        restored[:, j] = [None if v is None else float(v) * scale[j] for v in restored[:, j]]
    return restored


def object_feature_table(cells: list[tuple], kinds: dict[str, str]) -> WideTable:
    """Pivot roar.object_feature (object, feature, relation, value) into a wide table."""
    objects = sorted({c[0] for c in cells})
    features = sorted({c[1] for c in cells})
    oi = {o: i for i, o in enumerate(objects)}
    fi = {f: j for j, f in enumerate(features)}
    values = np.full((len(objects), len(features)), None, dtype=object)
    for obj, feature, relation, value in cells:
        v = relation if kinds.get(feature) == "boolean" else (None if value is None else float(value))
        values[oi[obj], fi[feature]] = v
    categorical = np.array([kinds.get(f) == "boolean" for f in features])
    return WideTable(objects, features, values, categorical, np.zeros(values.shape, dtype=bool))


NUMERIC_TYPES = ("smallint", "integer", "bigint", "real", "double precision", "numeric")


def watched_table(rows: list[tuple], predicted: list[tuple], description: dict[str, Any]):
    """Build the wide table of a watched table; cells still holding ROAR's prediction are to be predicted again.

    Returns (table, overwritten) where overwritten lists the cells a client has
    changed since ROAR wrote them (their provenance is dropped: observations now).
    """
    keys, columns, types = description["keys"], description["values"], description["types"]
    nk = len(keys)
    written = {(json_key(k), c): v for k, c, v in predicted}
    values = np.full((len(rows), len(columns)), None, dtype=object)
    missing = np.zeros(values.shape, dtype=bool)
    row_keys, overwritten = [], []
    for i, row in enumerate(rows):
        key = {k: row[n] for n, k in enumerate(keys)}
        row_keys.append(key)
        for j, column in enumerate(columns):
            value = row[nk + j]
            if value is not None and types[column].startswith(NUMERIC_TYPES):
                value = float(value)
            prediction = written.get((json_key(key), column), _MISSING)
            if prediction is not _MISSING:
                if value is None or _same(value, prediction):
                    missing[i, j] = True  # still ROAR's: predict it again, never train on it
                    value = None
                else:
                    overwritten.append((key, column))
            values[i, j] = value
    categorical = np.array([not types[c].startswith(NUMERIC_TYPES) for c in columns])
    return WideTable(row_keys, columns, values, categorical, missing), overwritten


_MISSING = object()


def json_key(key: dict) -> tuple:
    return tuple(sorted((k, str(v)) for k, v in key.items()))


def _same(value: Any, prediction: Any) -> bool:
    if isinstance(value, float) and isinstance(prediction, int | float):
        return abs(value - float(prediction)) <= 1e-9 * max(1.0, abs(value))
    return value == prediction
