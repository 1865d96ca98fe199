"""One refit: from a snapshot's rows to predictions for every missing cell.

Pure data in, pure data out (no database code): the loop reads the snapshot
with roar.db.learning, calls one of the ``refit_*`` functions here, and writes
what they return with the guarded writers.

Learner choice, by the table's shape:

* relation tables (``roar.action_object`` as objects × (action, role);
  ``roar.interaction`` per pair action as object × other object, and all
  single-object actions together as object × action) → the best of the
  factorisation and Knowledge Propagation (each with and without the numeric
  object features), an RBF SVC on the features, the smoothed marginals and
  a stacked pool, by K-fold cross-validation (roar.worker.selection); between
  selections the chosen learner is refitted warm with its calibration kept;
* attribute tables (``roar.object_feature`` as objects × features, watched
  wide tables) → the best of KGHA, KnowledgePropagation (all-categorical
  tables) and JointSVM (boolean columns predicted from numeric ones, the rest
  by KGHA), chosen by accuracy on held-out observed cells.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from roar.db.factors import AffordanceFactors
from roar.learners import KGHA, JointSVM, KnowledgePropagation
from roar.learners.active import select as select_batch
from roar.learners.calibration import expected_calibration_error
from roar.worker import selection

SEP = "\x1f"  # joins action and role into one column entity
SELECTION_SEED = 0  # fixes the cross-validation folds; recorded in every run's metrics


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


SUGGESTION_POOL = 20_000  # above the cap: untried cells drawn at random to choose the suggestions from


# ------------------------------------------------------------------ relation matrices
@dataclass
class MatrixFit:
    predictions: list[tuple[Hashable, Hashable, Any, float]]
    suggestions: list[tuple[Hashable, Hashable, Any, float]]
    metrics: dict[str, Any]
    model: selection.SelectedModel | None
    served: selection.SelectedModel | None = None

    @property
    def learner(self) -> str:
        """The run's learner name; "constant" when one value was observed (every cell gets it, at 0.5)."""
        return "constant" if self.model is None else self.model.name


def fit_relation_matrix(
    observed: Sequence[tuple[Hashable, Hashable, Any]],
    requested: Sequence[tuple[Hashable, Hashable]],
    features: dict[Hashable, np.ndarray] | None,
    same_entities: bool,
    limits: Limits,
    previous: selection.SelectedModel | None = None,
    servable: bool = False,
) -> MatrixFit:
    """Choose (or refit) the learner on observed cells; predict requested cells and the untried cross product.

    Confidence is the calibrated probability that the predicted category is
    right; an entity the model never saw gets the prior (never an error).
    When the cross product exceeds ``limits.cap`` and the table can be
    served from factors (``servable``), only the requested cells, the cells
    of the most observed rows (``limits.hot_cells``) and the suggestions are
    predicted here; the returned ``served`` model answers every other cell.
    """
    if not observed:
        return MatrixFit([], [], {"observed": 0}, None)
    started = time.perf_counter()
    X = np.array([(r, c) for r, c, _ in observed], dtype=object)
    y = np.array([v for _, _, v in observed], dtype=object)
    if len({type(v) for v in y}) == 1:
        y = np.array(y.tolist())
    rows_f = cols_f = None
    if features:
        entities = {*X[:, 0], *([*X[:, 1]] if same_entities else [])}
        rows_f = {e: v for e, v in features.items() if e in entities or same_entities}
        cols_f = rows_f if same_entities else None
    if len(set(y.tolist())) < 2:
        # one category only (e.g. web mining yields positives alone): nothing tells the cells apart,
        # so every prediction is that category at confidence 0.5, a coin flip, never a certainty
        only = _plain(y[0])
        cells = _cells_to_predict(observed, requested, same_entities, limits)
        predictions = [(r, c, only, 0.5) for r, c in cells]
        return MatrixFit(predictions, [], {"observed": len(y), "classes": 1}, None)
    model, chosen = _chosen_model(X, y, (rows_f, cols_f), previous)
    fit_seconds = time.perf_counter() - started
    rows, cols = _entities(observed, requested, same_entities)
    served = None
    if servable and len(rows) * len(cols) > limits.cap and len(model.classes_) == 2:
        served = model.serving(X, y, (rows_f, cols_f))
        cells = _materialised_cells(observed, requested, rows, cols, same_entities, limits)
        pool = [*cells, *_untried_sample(observed, cells, rows, cols, same_entities, SUGGESTION_POOL)]
    else:
        cells = _cells_to_predict(observed, requested, same_entities, limits)
        pool = cells
    predictions = _predict_cells(model, cells)
    if served is None and len(cells) > limits.cap:
        predictions = _top_k_per_row(predictions, limits.top_k, {(r, c) for r, c in requested})
        pool = [(r, c) for r, c, _, _ in predictions]
    # every predicted cell is untried, the requested ones too: after the first refit every unobserved cell of
    # roar.action_object is a row (NULL or predicted), so excluding them would leave nothing to suggest
    suggestions = []
    if pool and limits.suggestions > 0:
        proba = model.predict_proba(np.array(pool, dtype=object))
        picks = select_batch(proba, pool, min(limits.suggestions, len(pool)), X.tolist(), SELECTION_SEED)
        labels = model.classes_[proba[picks].argmax(axis=1)]
        suggestions = [(*pool[i], _plain(v), float(proba[i].max())) for i, v in zip(picks, labels, strict=True)]
    if served is not None:  # the suggested cells are materialised too
        have = {(r, c) for r, c, _, _ in predictions}
        predictions += [s for s in suggestions if (s[0], s[1]) not in have]
    metrics = {"observed": len(y), "classes": len(model.classes_), **chosen, "fit_seconds": round(fit_seconds, 4)}
    if served is not None:
        metrics["served"] = {"learner": served.name, "materialised_cells": len(predictions),
                             "cells": len(rows) * len(cols)}  # fmt: skip
    return MatrixFit(predictions, suggestions, metrics, model, served)


def _chosen_model(X, y, features, previous: selection.SelectedModel | None):
    """The model to predict with, and what to record about how it was chosen.

    A first fit (or new categories) selects now; a table grown by a quarter
    keeps refitting its current choice while the selection runs in the
    background, and adopts the result on the first refit after it finished.
    """
    classes = np.unique(y)
    if previous is not None:
        finished = previous.finished_selection()
        if finished is not None and np.array_equal(finished.classes_, classes):
            adopted = f"adopted the background selection ({previous.pending_reason})"
            return finished.refit(X, y, features), {**finished.report, "selection": adopted}
    reason = selection.needs_selection(previous, len(y), classes)
    if previous is None or reason in ("first fit", "the categories changed"):
        model = selection.select(X, y, features, seed=SELECTION_SEED)
        return model, {**model.report, "selection": reason}
    model = previous.refit(X, y, features)
    # the last selection's table travels with every run, so the latest run always shows it
    record = {**model.report, "selection": f"reused the choice made on {model.selected_at} observed cells"}
    if reason is not None:
        model.start_selection(X, y, features, SELECTION_SEED, reason)
        record["selection"] += f"; selecting again in the background: {reason}"
    elif model.pending is not None:
        record["selection"] += "; a selection is running in the background"
    return model, record


def _entities(observed, requested, same_entities) -> tuple[list[Hashable], list[Hashable]]:
    rows = sorted({r for r, _, _ in observed} | {r for r, _ in requested}, key=str)
    cols = sorted({c for _, c, _ in observed} | {c for _, c in requested}, key=str)
    if same_entities:
        rows = cols = sorted(set(rows) | set(cols), key=str)
    return rows, cols


def _materialised_cells(observed, requested, rows, cols, same_entities, limits) -> list[tuple[Hashable, Hashable]]:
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


def _untried_sample(observed, taken, rows, cols, same_entities, n: int) -> list[tuple[Hashable, Hashable]]:
    """Up to ``n`` untried cells drawn at random (seeded) outside ``taken``: where suggestions are looked for."""
    rng = np.random.default_rng(SELECTION_SEED)
    excluded = {(r, c) for r, c, _ in observed} | set(taken)
    drawn = zip(rng.integers(0, len(rows), 2 * n).tolist(), rng.integers(0, len(cols), 2 * n).tolist(), strict=True)
    sample = dict.fromkeys((rows[i], cols[j]) for i, j in drawn)
    return [cell for cell in sample if cell not in excluded and not (same_entities and cell[0] == cell[1])][:n]


def _cells_to_predict(observed, requested, same_entities, limits) -> list[tuple[Hashable, Hashable]]:
    seen = {(r, c) for r, c, _ in observed}
    rows, cols = _entities(observed, requested, same_entities)
    cells = [(r, c) for r, c in requested if (r, c) not in seen]
    wanted = set(cells)
    for r in rows:
        for c in cols:
            if (same_entities and r == c) or (r, c) in seen or (r, c) in wanted:
                continue
            cells.append((r, c))
    return cells


def _predict_cells(model: selection.SelectedModel, cells) -> list[tuple[Hashable, Hashable, Any, float]]:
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


# ------------------------------------------------------------------ knowledge tables
def object_features(rows: list[tuple]) -> dict[str, np.ndarray]:
    """Numeric object features as vectors, each feature divided by its largest magnitude (a missing one: its mean).

    The learners standardise features themselves; the division only keeps
    values PostgreSQL accepts (up to 1.8e308) from overflowing in a mean or a
    variance.
    """
    if not rows:
        return {}
    features = sorted({f for _, f, _ in rows})
    objects = sorted({o for o, _, _ in rows})
    index, at = {f: j for j, f in enumerate(features)}, {o: i for i, o in enumerate(objects)}
    matrix = np.full((len(objects), len(features)), np.nan)
    for obj, feature, value in rows:
        matrix[at[obj], index[feature]] = float(value)
    largest = np.nanmax(np.abs(matrix), axis=0)
    matrix /= np.where(largest > 0, largest, 1.0)
    matrix = np.where(np.isnan(matrix), np.nanmean(matrix, axis=0), matrix)
    return {obj: matrix[i] for i, obj in enumerate(objects)}


def refit_action_object(snapshot_rows: dict[str, list[tuple]], features, limits: Limits, previous=None):
    observed = [(obj, f"{action}{SEP}{role or ''}", bool(rel)) for obj, action, role, rel in snapshot_rows["observed"]]
    requested = [(obj, f"{action}{SEP}{role or ''}") for obj, action, role in snapshot_rows["requested"]]
    fit = fit_relation_matrix(observed, requested, features, False, limits, previous, servable=True)
    result = RefitResult(fit.learner, _params(fit.model), len(observed), fit.metrics)
    if fit.served is not None:
        result.served = _served(fit.served)
    one_sided = one_sided_columns(observed)
    if one_sided:
        result.metrics["one_sided_columns"] = sorted("/".join(filter(None, _action_role(c))) for c in one_sided)
    for obj, col, value, confidence in fit.predictions:
        # a column observed with one value only (web mining finds what affords an action, never what does not)
        # says nothing about how rare that value is among the objects not observed: its held-out cells are all
        # of that value too, so cross-validation cannot see the bias. Such a prediction is a coin flip.
        result.predictions.append((*_action_role(col), obj, value, 0.5 if col in one_sided else confidence))
    for obj, col, value, confidence in fit.suggestions:
        action, role = _action_role(col)
        result.suggestions.append(({"action": action, "role": role, "object": obj}, value, confidence))
    return result, fit.model


def one_sided_columns(observed: Sequence[tuple[Hashable, Hashable, Any]]) -> set[Hashable]:
    """The columns whose every observation has the same value, in a table that has seen both values."""
    seen: dict[Hashable, set] = {}
    for _, col, value in observed:
        seen.setdefault(col, set()).add(value)
    if len(set().union(*seen.values())) < 2:
        return set()  # a one-valued table is handled whole (fit_relation_matrix: confidence 0.5 everywhere)
    return {col for col, values in seen.items() if len(values) == 1}


def _served(model: selection.SelectedModel) -> AffordanceFactors:
    """A factorisation of roar.action_object as the database stores it: per-cell terms, then the calibration."""
    factorisation = model.estimator
    scores = factorisation.binary_scores()
    knots = model.calibration.knots
    changed = getattr(factorisation, "touched_", None)
    removed: tuple[list, list] = getattr(factorisation, "removed_", ([], []))
    return AffordanceFactors(
        objects=[str(o) for o in scores.rows],
        object_factors=scores.row_factors,
        object_bias=scores.row_bias,
        columns=[_action_role(c) for c in scores.cols],
        column_factors=scores.col_factors,
        column_bias=scores.col_bias,
        offset=scores.offset,
        temperature=scores.temperature * model.calibration.temperature,
        knots=None if knots is None else (knots[0].tolist(), knots[1].tolist()),
        rank=int(factorisation.rank),
        generation=factorisation.generation_,
        updates=factorisation.updates_,
        changed=None if changed is None else ([str(o) for o in changed[0]], [_action_role(c) for c in changed[1]]),
        removed=([str(o) for o in removed[0]], [_action_role(c) for c in removed[1]]),
    )


def _action_role(column: Hashable) -> tuple[str, str | None]:
    action, role = str(column).split(SEP)
    return action, role or None


def refit_interaction(snapshot_rows: dict[str, list[tuple]], features, limits: Limits, previous=None):
    arity = dict(snapshot_rows["actions"])
    by_action: dict[str, list[tuple]] = {}
    single: list[tuple] = []
    for action, obj, other, effect in snapshot_rows["observed"]:
        if arity.get(action) == 2:
            by_action.setdefault(action, []).append((obj, other, effect))
        else:
            single.append((obj, action, effect))
    requested_pairs: dict[str, list[tuple]] = {}
    requested_single: list[tuple] = []
    for action, obj, other in snapshot_rows["requested"]:
        if arity.get(action) == 2:
            requested_pairs.setdefault(action, []).append((obj, other))
        else:
            requested_single.append((obj, action))
    result = RefitResult("", {}, len(snapshot_rows["observed"]))
    models = previous if isinstance(previous, dict) else {}
    fitted: dict[str | None, selection.SelectedModel | None] = {}
    learners: dict[str, str] = {}
    for action in sorted(set(by_action) | set(requested_pairs)):
        fit = fit_relation_matrix(
            by_action.get(action, []), requested_pairs.get(action, []), features, True, limits, models.get(action)
        )
        fitted[action] = fit.model
        learners[action] = fit.learner
        result.metrics[action] = fit.metrics
        result.params.setdefault("per_matrix", {})[action] = _params(fit.model)
        result.predictions += [(action, obj, other, value, conf) for obj, other, value, conf in fit.predictions]
        result.suggestions += [
            ({"action": action, "object": obj, "other_object": other}, value, conf)
            for obj, other, value, conf in fit.suggestions
        ]
    if single or requested_single:
        fit = fit_relation_matrix(single, requested_single, features, False, limits, models.get(None))
        fitted[None] = fit.model
        learners["single-object actions"] = fit.learner
        result.metrics["single-object actions"] = fit.metrics
        result.params.setdefault("per_matrix", {})["single-object actions"] = _params(fit.model)
        result.predictions += [(action, obj, None, value, conf) for obj, action, value, conf in fit.predictions]
        result.suggestions += [
            ({"action": action, "object": obj, "other_object": None}, value, conf)
            for obj, action, value, conf in fit.suggestions
        ]
    result.suggestions.sort(key=lambda s: s[2])  # across matrices: least sure first
    result.suggestions = result.suggestions[: limits.suggestions]
    distinct = set(learners.values())
    result.learner = distinct.pop() if len(distinct) == 1 else "; ".join(f"{m}: {n}" for m, n in learners.items())
    return result, fitted


def _params(model: selection.SelectedModel | None) -> dict[str, Any]:
    """The chosen learner's hyper-parameters, with the values cross-validation picked (``*_`` attributes)."""
    if model is None:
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


# ------------------------------------------------------------------ wide tables
@dataclass
class WideTable:
    """Rows × columns with None for missing; ``categorical`` marks non-numeric columns."""

    row_keys: list[Any]
    columns: list[str]
    values: np.ndarray  # object array
    categorical: np.ndarray
    missing: np.ndarray  # cells to predict


def refit_wide(table: WideTable, limits: Limits, seed: int = SELECTION_SEED) -> RefitResult:
    """Choose the learner by K-fold cross-validation on observed cells, refit it on all, fill the missing cells.

    Each fold's observed cells are hidden from every candidate, filled, and
    compared with what was observed (seeded folds, recorded). Categorical
    cells give accuracy, the log loss and the calibration error of the
    candidate's confidence in them; numeric cells a clipped R². The best mean
    score wins. Wide tables are small, so this runs on every refit.
    """
    observed = ~table.missing & _present(table.values)
    n_observed = int(observed.sum())
    result = RefitResult("constant", {}, n_observed)
    if n_observed == 0 or len(table.row_keys) < 2:
        return result
    table, scale = _scaled(table)
    candidates = _wide_candidates(table)
    cells = np.argwhere(observed)
    k_folds = selection.FOLDS if len(cells) >= 50 else 3
    rows: dict[str, dict[str, Any]] = {}
    if len(cells) >= selection.TINY_TABLE and len(candidates) > 1:
        folds = selection.fold_ids(len(cells), k_folds, seed)
        for name, fill in candidates.items():
            held_values, held_conf = [], []
            try:
                for f in range(k_folds):
                    held = cells[folds == f]
                    masked = table.values.copy()
                    masked[held[:, 0], held[:, 1]] = None
                    filled, confidence = fill(masked, table.categorical)
                    held_values.append(filled[held[:, 0], held[:, 1]])
                    held_conf.append(confidence[held[:, 0], held[:, 1]])
            except ValueError as exc:
                rows[name] = {"error": str(exc)}
                continue
            order = np.concatenate([np.flatnonzero(folds == f) for f in range(k_folds)])
            rows[name] = _wide_metrics(
                np.concatenate(held_values), np.concatenate(held_conf).astype(float), table, cells[order]
            )
        scheme = {"scheme": f"{k_folds}-fold, random over observed cells", "k": k_folds, "seed": seed,
                  "cells": len(cells)}  # fmt: skip
        reason = "best cross-validated score (categorical accuracy, numeric clipped R²)"
    else:
        scheme = None
        reason = f"{len(cells)} observed cells or one candidate: no cross-validation"
    usable = {k: v["score"] for k, v in rows.items() if "score" in v}
    chosen = max(usable, key=lambda name: usable[name]) if usable else next(iter(candidates))
    filled, confidence = candidates[chosen](table.values, table.categorical)
    filled = _unscaled(filled, scale)
    result.learner = chosen
    result.metrics = {"chosen": chosen, "reason": reason, "candidates": rows, "folds": scheme}
    targets = np.argwhere(table.missing | (~observed & ~_present(table.values)))
    for i, j in targets:
        value = filled[i, j]
        if value is None or (isinstance(value, float) and np.isnan(value)):
            continue
        conf = confidence[i, j]
        conf = 0.0 if conf is None or not np.isfinite(conf) else float(np.clip(conf, 0.0, 1.0))
        result.predictions.append((table.row_keys[i], table.columns[j], _plain(value), conf))
    ranked = sorted(result.predictions, key=lambda p: p[3])[: limits.suggestions]
    result.suggestions = [({"row": key, "column": col}, value, conf) for key, col, value, conf in ranked]
    return result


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


def _wide_metrics(values: np.ndarray, confidence: np.ndarray, table: WideTable, cells: np.ndarray) -> dict:
    """Score, and for categorical cells accuracy / log loss / ECE of the confidence that the value is right."""
    categorical = table.categorical[cells[:, 1]]
    truth = table.values[cells[:, 0], cells[:, 1]]
    scores = _held_out_scores(values, truth, cells, table)
    out: dict[str, Any] = {"score": round(float(np.mean(scores)), 4)}
    if categorical.any():
        right = np.array([v == t for v, t in zip(values[categorical], truth[categorical], strict=True)])
        conf = np.clip(np.nan_to_num(confidence[categorical], nan=0.0), 1e-6, 1 - 1e-6)
        out.update(
            accuracy=round(float(right.mean()), 4),
            log_loss=round(float(-np.where(right, np.log(conf), np.log(1 - conf)).mean()), 4),
            ece=round(expected_calibration_error(conf, right), 4),
            categorical_cells=int(categorical.sum()),
        )
    return out


def _wide_candidates(table: WideTable):
    def kgha(values, categorical):
        return KGHA(categorical=list(np.flatnonzero(categorical)), random_state=0).fit(values).complete()

    candidates = {"KGHA": kgha, "KNN imputation": _knn_fill}
    if table.categorical.all():
        candidates["KnowledgePropagation"] = _kp_fill
    if table.categorical.any() and (~table.categorical).any():
        booleans = [j for j in np.flatnonzero(table.categorical) if _is_boolean_column(table.values[:, j])]
        if booleans:
            candidates["JointSVM+KGHA"] = lambda values, categorical: _joint_svm_fill(values, categorical, booleans)
    return candidates


KNN_NEIGHBOURS = 5  # scikit-learn's KNNImputer default


def _knn_fill(values, categorical):
    """The k nearest rows (NaN-aware Euclidean on standardised numbers and one-hot categories) that observed
    the column: their majority (confidence: its share of the votes) or mean (confidence: 1 − their variance
    relative to the column's)."""
    from sklearn.metrics.pairwise import nan_euclidean_distances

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
            std = np.nanstd(column) or 1.0
            block = ((column - np.nanmean(column)) / std)[:, None]
        blocks.append(block)
    distance = nan_euclidean_distances(np.hstack(blocks))
    np.fill_diagonal(distance, np.inf)
    distance = np.nan_to_num(distance, nan=np.inf)
    filled, confidence = values.copy(), np.full(values.shape, np.nan)
    for i, j in np.argwhere(~observed):
        donors = np.flatnonzero(observed[:, j])
        if not len(donors):
            continue
        nearest = donors[np.argsort(distance[i, donors], kind="stable")[:KNN_NEIGHBOURS]]
        if categorical[j]:
            votes = Counter(str(values[d, j]) for d in nearest)
            label, count = votes.most_common(1)[0]
            filled[i, j] = next(values[d, j] for d in nearest if str(values[d, j]) == label)
            confidence[i, j] = count / len(nearest)
        else:
            neighbours = np.array([float(values[d, j]) for d in nearest])
            column = np.array([float(values[d, j]) for d in donors])
            filled[i, j] = float(neighbours.mean())
            confidence[i, j] = float(np.clip(1.0 - neighbours.var() / (column.var() or 1.0), 0.0, 1.0))
    return filled, confidence


def _is_boolean_column(column) -> bool:
    present = {v for v in column if v is not None}
    return bool(present) and present <= {True, False}


def _kp_fill(values, categorical):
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
            allowed = np.array([name in original for name in names])
            share = np.where(allowed, p, 0.0)
            if share.sum() <= 0:
                continue
            share /= share.sum()
            best = int(share.argmax())
            filled[i, j] = original[names[best]]
            confidence[i, j] = float(share[best])
    return filled, confidence


def _joint_svm_fill(values, categorical, booleans):
    filled, confidence = KGHA(categorical=list(np.flatnonzero(categorical)), random_state=0).fit(values).complete()
    numeric = [j for j in range(values.shape[1]) if not categorical[j]]
    X = np.array(
        [[np.nan if values[i, j] is None else float(values[i, j]) for j in numeric] for i in range(len(values))]
    )
    means = np.nanmean(X, axis=0)
    X = np.where(np.isnan(X), means, X)
    X = (X - X.mean(0)) / np.where(X.std(0) > 0, X.std(0), 1.0)
    Y = np.array(
        [[np.nan if values[i, j] is None else float(bool(values[i, j])) for j in booleans] for i in range(len(values))]
    )
    trainable = ~np.isnan(Y).all(axis=1)
    if trainable.sum() < 4:
        raise ValueError("too few rows with boolean observations for JointSVM")
    model = JointSVM(random_state=0).fit(X[trainable], Y[trainable])
    proba = model.predict_proba(X)
    predicted = model.predict(X)
    for t, j in enumerate(booleans):
        for i in np.flatnonzero(np.isnan(Y[:, t])):
            filled[i, j] = bool(predicted[i, t])
            confidence[i, j] = float(max(proba[i, t], 1 - proba[i, t]))
    return filled, confidence


def _held_out_scores(filled, truth, cells, table: WideTable) -> list[float]:
    scores = []
    for value, actual, (_, j) in zip(filled, truth, cells, strict=True):
        if table.categorical[j]:
            scores.append(float(value == actual))
        else:
            column = np.array([float(v) for v in table.values[:, j] if v is not None])
            std = column.std() or 1.0
            error = (float(value) - float(actual)) / std
            scores.append(1.0 - min(error**2, 1.0))
    return scores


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
