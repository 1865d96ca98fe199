"""The kinds of table the worker keeps filled: how each is read, fitted and written, in one place.

``roar.refit_job.kind`` names one of :func:`registry`'s kinds. A kind knows
the snapshot queries of its table, how to turn a snapshot into a refit (the
pure functions of :mod:`roar.worker.refit` and :mod:`roar.worker.wide`,
which choose the learner) and how to write the result with the guarded
writers of :mod:`roar.db.predictions`. The loop only asks the registry; a
new kind of learned table is one class here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import psycopg

from roar.db import factors, predictions, snapshots
from roar.db.snapshots import (
    AffordanceSnapshot,
    FeatureSnapshot,
    InteractionSnapshot,
    Reader,
    SideInformation,
    Snapshot,
    WatchedSnapshot,
    WatchedTable,
)
from roar.worker import refit, wide
from roar.worker.engine import SelectedModel
from roar.worker.evidence import Evidence
from roar.worker.features import side_features
from roar.worker.refit import SEP, Fitting, Limits, RefitResult

INTEGER_TYPES = ("smallint", "integer", "bigint")
TableModel = dict[str | None, SelectedModel | None]  # a table's chosen learner per matrix (None: the only one)


@dataclass
class Fitted:
    """A refit's result and what writing it needs besides (cells of a watched table a client overwrote)."""

    table: str
    result: RefitResult
    model: TableModel = field(default_factory=dict)  # handed back as ``previous`` on the next refit (warm starts)
    overwritten: list[tuple[dict, str]] = field(default_factory=list)
    unusable: set[tuple[tuple, str]] = field(default_factory=set)  # (row key, column) cells never to be written


class TableKind(Protocol):
    name: ClassVar[str]
    # True when reading or writing the table runs code its owner wrote (triggers, policies): the loop then
    # gives each of those transactions a session of its own (roar.db.connect.isolated)
    runs_client_code: ClassVar[bool]

    def reader(self, conn: psycopg.Connection, table: str) -> Reader[Any]: ...

    def fit(self, snapshot: Snapshot[Any], limits: Limits, previous: TableModel, fitting: Fitting) -> Fitted: ...

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int: ...


def _features(side: SideInformation) -> dict[Hashable, Any]:
    return side_features([(f.object, f.feature, f.value) for f in side.features],
                         [(c.object, c.category) for c in side.categories])  # fmt: skip


def _column(action: str, role: str | None) -> str:
    """An (action, role) pair as one column of the objects × (action, role) matrix."""
    return f"{action}{SEP}{role or ''}"


def _action_role(column: Hashable) -> tuple[str, str | None]:
    action, role = str(column).split(SEP)
    return action, role or None


class RoleTypes:
    """Which objects may fill a role (``roar.role_category``): a typed role takes only its category's objects."""

    def __init__(self, rows: Sequence[snapshots.RoleType]) -> None:
        self.allowed = {(r.action, r.role): set(r.objects or ()) for r in rows}

    def admits(self, action: str, role: str | None, obj: Hashable) -> bool:
        allowed = self.allowed.get((action, role))
        return allowed is None or obj in allowed


class ActionObject:
    """``roar.action_object``: objects × (action, role), with the objects' side features.

    Above the prediction cap its factorisation is stored too (roar/db/factors.py), and answers every cell
    that has no row.
    """

    name: ClassVar[str] = "action_object"
    runs_client_code: ClassVar[bool] = False  # ROAR's own tables: only ROAR's triggers

    def reader(self, conn: psycopg.Connection, table: str) -> Reader[AffordanceSnapshot]:
        return snapshots.read_action_object

    def fit(self, snapshot: Snapshot[AffordanceSnapshot], limits: Limits, previous: TableModel,
            fitting: Fitting) -> Fitted:  # fmt: skip
        data = snapshot.data
        observed = [(c.object, _column(c.action, c.role), bool(c.relation)) for c in data.observed]
        sources = [c.source for c in data.observed]
        requested = [(c.object, _column(c.action, c.role)) for c in data.requested]
        types = RoleTypes(data.side.role_types)

        def admit(obj: Hashable, column: Hashable) -> bool:
            return types.admits(*_action_role(column), obj)

        fit = refit.fit_relation_matrix(observed, requested, _features(data.side), False, limits, previous.get(None),
                                        servable=True, categories=2, fitting=fitting, admit=admit,
                                        sources=sources)  # fmt: skip
        result = RefitResult(fit.learner, refit.params_of(fit.model), len(observed), fit.metrics)
        if fit.served is not None:
            result.served = _served(fit.served)
        result.predictions = [(*_action_role(col), obj, value, confidence)
                              for obj, col, value, confidence in fit.predictions]  # fmt: skip
        for obj, col, value, confidence in fit.suggestions:
            action, role = _action_role(col)
            result.suggestions.append(({"action": action, "role": role, "object": obj}, value, confidence))
        return Fitted(snapshot.table_name, result, {None: fit.model})

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        written = predictions.write(conn, predictions.ACTION_OBJECT, run, fitted.result.predictions)
        if fitted.result.served is None:
            factors.clear(conn)
        else:
            fitted.result.metrics["served"]["factor_rows_written"] = factors.write(conn, run, fitted.result.served)
        return written


def _served(model: SelectedModel) -> factors.AffordanceFactors:
    """A factorisation of roar.action_object as the database stores it: per-cell terms, then the calibration."""
    factorisation = model.estimator
    scores = factorisation.binary_scores()
    calibrator = model.calibrator
    assert calibrator is not None
    context = model.context
    changed = getattr(factorisation, "touched_", None)
    removed: tuple[list, list] = getattr(factorisation, "removed_", ([], []))
    knots = calibrator.knots_
    return factors.AffordanceFactors(
        objects=[str(o) for o in scores.rows],
        object_factors=scores.row_factors,
        object_bias=scores.row_bias,
        columns=[_action_role(c) for c in scores.cols],
        column_factors=scores.col_factors,
        column_bias=scores.col_bias,
        offset=scores.offset,
        temperature=scores.temperature,
        calibration=[_padded(calibrator.params_for(s), SERVED_WIDTH) for s in SERVED_STRATA],
        knots=None if knots is None else (knots[0].tolist(), knots[1].tolist()),
        object_observations=[context.row_counts.get(o, 0) for o in scores.rows],
        column_observations=[context.col_counts.get(c, 0) for c in scores.cols],
        column_strata=[int(context.column_stratum(c)) for c in scores.cols],
        column_p_true=[_claimed_p_true(context, c) for c in scores.cols],
        rank=int(factorisation.rank),
        generation=factorisation.generation_,
        updates=factorisation.updates_,
        changed=None if changed is None else ([str(o) for o in changed[0]], [_action_role(c) for c in changed[1]]),
        removed=([str(o) for o in removed[0]], [_action_role(c) for c in removed[1]]),
    )


def _claimed_p_true(context: Any, column: Hashable) -> float | None:
    """p(true) of a one-sided column's cells (None for any other column): its value at that value's share."""
    if column not in context.claims:
        return None
    value = context.claims[column]
    share = float(context.shares.get(value, 0.5))
    return share if bool(value) else 1.0 - share


SERVED_STRATA = (
    Evidence.ORDINARY,
    Evidence.UNANIMOUS_COLUMN,
    Evidence.ONE_SIDED_SOURCE,
    Evidence.UNSEEN_WITH_FEATURES,
)  # the view's strata 1-4 (column stratum + 1; 4: an unobserved object)
SERVED_WIDTH = 4  # a, b and the two covariates' coefficients (roar.affordance_model.calibration_width)


def _padded(theta: list[float], width: int) -> list[float]:
    """θ of a calibrator fitted without some covariates: their coefficients are 0."""
    return [*theta, *([0.0] * (width - len(theta)))][:width]


class Interaction:
    """``roar.interaction``: one object × object matrix per pair action, one object × action for the rest."""

    name: ClassVar[str] = "interaction"
    runs_client_code: ClassVar[bool] = False

    def reader(self, conn: psycopg.Connection, table: str) -> Reader[InteractionSnapshot]:
        return snapshots.read_interaction

    def fit(self, snapshot: Snapshot[InteractionSnapshot], limits: Limits, previous: TableModel,
            fitting: Fitting) -> Fitted:  # fmt: skip
        data = snapshot.data
        actions = {a.name: (a.arity, len(a.effects), a.roles) for a in data.actions}
        matrices = _matrices(data, actions)
        result = RefitResult("", {}, len(data.observed))
        fitted: TableModel = {}
        learners: dict[str, str] = {}
        features, types = _features(data.side), RoleTypes(data.side.role_types)
        for key in sorted(matrices, key=lambda k: (k is None, k or "")):
            m = matrices[key]
            label = key or "single-object actions"
            fit = refit.fit_relation_matrix(m.observed, m.requested, features,
                                            _same_objects(m.observed, m.requested, key), limits, previous.get(key),
                                            categories=_categories(actions, key), fitting=fitting,
                                            admit=_admit(types, actions, key), sources=m.sources)  # fmt: skip
            fitted[key], learners[label] = fit.model, fit.learner
            result.metrics[label] = fit.metrics
            result.params.setdefault("per_matrix", {})[label] = refit.params_of(fit.model)
            result.predictions += [_interaction_cell(key, obj, col, value, conf)
                                   for obj, col, value, conf in fit.predictions]  # fmt: skip
            result.suggestions += [({"action": key or col, "object": obj, "other_object": col if key else None},
                                    value, conf) for obj, col, value, conf in fit.suggestions]  # fmt: skip
        result.suggestions.sort(key=lambda s: s[2])  # across matrices: least sure first
        result.suggestions = result.suggestions[: limits.suggestions]
        distinct = set(learners.values())
        result.learner = distinct.pop() if len(distinct) == 1 else "; ".join(f"{m}: {n}" for m, n in learners.items())
        return Fitted(snapshot.table_name, result, fitted)

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        return predictions.write(conn, predictions.INTERACTION, run, fitted.result.predictions)


Actions = dict[str, tuple[int, int, list[str]]]  # name → (arity, number of effects, roles)


@dataclass
class _Matrix:
    observed: list[tuple] = field(default_factory=list)
    requested: list[tuple] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)


def _matrices(data: InteractionSnapshot, actions: Actions) -> dict[str | None, _Matrix]:
    """Observed and requested cells (and who observed each) per pair action (object × other object), and of
    every single-object action together (object × action) under the key None."""
    matrices: dict[str | None, _Matrix] = {}
    for c in data.observed:
        pair = actions.get(c.action, (1, 0, []))[0] == 2
        matrix = matrices.setdefault(c.action if pair else None, _Matrix())
        matrix.observed.append((c.object, c.other_object, c.effect) if pair else (c.object, c.action, c.effect))
        matrix.sources.append(c.source)
    for r in data.requested:
        pair = actions.get(r.action, (1, 0, []))[0] == 2
        matrices.setdefault(r.action if pair else None, _Matrix()).requested.append(
            (r.object, r.other_object) if pair else (r.object, r.action))  # fmt: skip
    return matrices


def _same_objects(observed: list[tuple], requested: list[tuple], key: str | None) -> bool:
    """Whether a pair action's two sides are the same objects (stacking: any object is below or above), so that
    every object × object pair is a cell -- or two sets (a tool used on objects: object × tool only)."""
    if key is None:
        return False
    below = {c[0] for c in observed} | {c[0] for c in requested}
    above = {c[1] for c in observed} | {c[1] for c in requested}
    return bool(below & above)


def _categories(actions: Actions, key: str | None) -> int:
    if key is not None:
        return actions.get(key, (2, 2, []))[1]
    return max([n for arity, n, _ in actions.values() if arity != 2] or [2])


def _admit(types: RoleTypes, actions: Actions, key: str | None) -> Callable[[Hashable, Hashable], bool]:
    """A pair action's object fills its NULL role, the other object its first role; a single action's object
    its NULL role."""
    if key is None:
        return lambda obj, action: types.admits(str(action), None, obj)
    roles = actions.get(key, (2, 0, []))[2]
    first = roles[0] if roles else None
    return lambda obj, other: types.admits(key, None, obj) and (first is None or types.admits(key, first, other))


def _interaction_cell(action: str | None, obj: Hashable, col: Hashable, value: Any, conf: float) -> tuple:
    """(action, object, other object, effect, confidence): a pair matrix's column is the other object, the
    single-object matrix's is the action."""
    return (action, obj, col, value, conf) if action is not None else (col, obj, None, value, conf)


class ObjectFeature:
    """``roar.object_feature``: a wide table of objects × features, boolean and numeric."""

    name: ClassVar[str] = "object_feature"
    runs_client_code: ClassVar[bool] = False

    def reader(self, conn: psycopg.Connection, table: str) -> Reader[FeatureSnapshot]:
        return snapshots.read_object_feature

    def fit(self, snapshot: Snapshot[FeatureSnapshot], limits: Limits, previous: TableModel,
            fitting: Fitting) -> Fitted:  # fmt: skip
        data = snapshot.data
        cells = [(c.object, c.feature, c.relation, c.value) for c in data.cells]
        table = wide.object_feature_table(cells, {k.name: k.kind for k in data.kinds})
        return Fitted(snapshot.table_name, wide.refit_wide(table, limits, stopping=fitting.stopping))

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        rows = [
            (obj, feature, value, None, confidence) if isinstance(value, bool)
            else (obj, feature, None, float(value), confidence)
            for obj, feature, value, confidence in fitted.result.predictions
        ]  # fmt: skip
        return predictions.write(conn, predictions.OBJECT_FEATURE, run, rows)


class Watched:
    """A user's table made intelligent with ``roar.watch``; its description is read with each snapshot."""

    name: ClassVar[str] = "watched"
    runs_client_code: ClassVar[bool] = True  # the owner's triggers and policies run in its reads and fills

    def __init__(self) -> None:
        self.tables: dict[str, WatchedTable] = {}

    def reader(self, conn: psycopg.Connection, table: str) -> Reader[WatchedSnapshot]:
        self.tables[table] = snapshots.watched_table(conn, table)
        return self.tables[table].reader(conn)

    def fit(self, snapshot: Snapshot[WatchedSnapshot], limits: Limits, previous: TableModel,
            fitting: Fitting) -> Fitted:  # fmt: skip
        table = self.tables[snapshot.table_name]
        description = {"keys": list(table.keys), "values": list(table.values), "types": table.types}
        rows, unusable = _usable(table, table.as_tuples(snapshot.data.rows))
        predicted = [(p.row_key, p.column_name, p.value) for p in snapshot.data.predicted]
        grid, overwritten = wide.watched_table(rows, predicted, description)
        result = wide.refit_wide(grid, limits, stopping=fitting.stopping)
        if unusable:
            counts: dict[str, int] = {}
            for _, column in unusable:
                counts[column] = counts.get(column, 0) + 1
            result.metrics["skipped_cells"] = {c: counts[c] for c in table.values if c in counts}
        # a cell ROAR wrote that now holds a value it cannot use is a client's: its provenance goes
        written = {(wide.json_key(p.row_key), p.column_name) for p in snapshot.data.predicted}
        overwritten += [(key, column) for key, column in unusable if (wide.json_key(key), column) in written]
        skip = {(wide.json_key(key), column) for key, column in unusable}
        return Fitted(snapshot.table_name, result, overwritten=overwritten, unusable=skip)

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        table = self.tables[fitted.table]
        predictions.forget_overwritten(conn, table, fitted.overwritten)
        cells = [
            (key, column, round(value) if table.types[column] in INTEGER_TYPES and isinstance(value, float) else value,
             confidence)
            for key, column, value, confidence in fitted.result.predictions
            if (wide.json_key(key), column) not in fitted.unusable and _finite(table, column, value)
        ]  # fmt: skip
        return predictions.write_watched(conn, table, run, cells)


def _numeric(table: WatchedTable, column: str) -> bool:
    return table.types[column].startswith(wide.NUMERIC_TYPES)


def _finite(table: WatchedTable, column: str, value: Any) -> bool:
    """A number a double can hold, for a numeric column; anything (a category) for the others.

    NaN and the infinities reach the learner as the strings "NaN" and "Infinity" (JSON has no such numbers),
    a numeric beyond 1.8e308 as an int that no float holds.
    """
    if not _numeric(table, column) or value is None:
        return True
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _usable(table: WatchedTable, rows: list[tuple]) -> tuple[list[tuple], list[tuple[dict, str]]]:
    """The rows with the values the learner cannot use as None, and those cells (row key, column).

    Such a cell is the client's value all the same: it is neither trained on nor written over, and the run
    says how many there were per column (``roar models``).
    """
    nk = len(table.keys)
    unusable: list[tuple[dict, str]] = []
    cleaned = []
    for row in rows:
        values = list(row)
        for j, column in enumerate(table.values):
            if not _finite(table, column, values[nk + j]):
                values[nk + j] = None
                unusable.append((dict(zip(table.keys, row[:nk], strict=True)), column))
        cleaned.append(tuple(values))
    return cleaned, unusable


def registry() -> dict[str, TableKind]:
    """One instance of every kind, by the name ``roar.refit_job.kind`` uses (a worker's own registry)."""
    kinds: list[TableKind] = [ActionObject(), Interaction(), ObjectFeature(), Watched()]
    return {kind.name: kind for kind in kinds}
