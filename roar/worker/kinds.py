"""The kinds of table the worker keeps filled: how each is read, fitted and written, in one place.

``roar.refit_job.kind`` names one of :data:`KINDS`. A kind knows the
snapshot queries of its table, how to turn a snapshot into a refit (the pure
functions of :mod:`roar.worker.refit`, which choose the learner) and how to
write the result with the guarded writers of :mod:`roar.db.predictions`. The
loop only asks the registry; a new kind of learned table is one class here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import psycopg

from roar.db import factors, predictions, snapshots
from roar.db.snapshots import Snapshot, WatchedTable
from roar.worker import refit

INTEGER_TYPES = ("smallint", "integer", "bigint")


@dataclass
class Fitted:
    """A refit's result and what writing it needs besides (cells of a watched table a client overwrote)."""

    table: str
    result: refit.RefitResult
    model: Any = None  # handed back as ``previous`` on the next refit of the same table (warm starts)
    overwritten: list[tuple[dict, str]] = field(default_factory=list)
    unusable: set[tuple[tuple, str]] = field(default_factory=set)  # (row key, column) cells never to be written


class TableKind(Protocol):
    name: ClassVar[str]
    # True when reading or writing the table runs code its owner wrote (triggers, policies): the loop then
    # gives each of those transactions a session of its own (roar.db.connect.isolated)
    runs_client_code: ClassVar[bool]

    def queries(self, conn: psycopg.Connection, table: str) -> dict[str, str]: ...

    def fit(self, snapshot: Snapshot, limits: refit.Limits, previous: Any) -> Fitted: ...

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int: ...


class RelationKind:
    """A relation table: snapshot queries, a refit of its matrices with the objects' numeric features, one writer."""

    name: ClassVar[str]
    runs_client_code: ClassVar[bool] = False  # ROAR's own tables: only ROAR's triggers
    snapshot_queries: ClassVar[dict[str, str]]
    target: ClassVar[predictions.CellTable]
    refit_table: ClassVar[Callable[..., tuple[refit.RefitResult, Any]]]

    def queries(self, conn: psycopg.Connection, table: str) -> dict[str, str]:
        return dict(self.snapshot_queries)

    def fit(self, snapshot: Snapshot, limits: refit.Limits, previous: Any) -> Fitted:
        rows = snapshot.rows
        result, model = type(self).refit_table(rows, refit.object_features(rows["features"]), limits, previous)
        return Fitted(snapshot.table_name, result, model)

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        return predictions.write(conn, self.target, run, fitted.result.predictions)


class ActionObject(RelationKind):
    """``roar.action_object``: objects × (action, role), with numeric object features as side information.

    Above the prediction cap its factorisation is stored too (roar/db/factors.py), and answers every cell
    that has no row.
    """

    name = "action_object"
    snapshot_queries = snapshots.ACTION_OBJECT
    target = predictions.ACTION_OBJECT
    refit_table = staticmethod(refit.refit_action_object)

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        written = super().write(conn, run, fitted)
        if fitted.result.served is None:
            factors.clear(conn)
        else:
            fitted.result.metrics["served"]["factor_rows_written"] = factors.write(conn, run, fitted.result.served)
        return written


class Interaction(RelationKind):
    """``roar.interaction``: one object × object matrix per pair action, one object × action for the rest."""

    name = "interaction"
    snapshot_queries = snapshots.INTERACTION
    target = predictions.INTERACTION
    refit_table = staticmethod(refit.refit_interaction)


class ObjectFeature:
    """``roar.object_feature``: a wide table of objects × features, boolean and numeric."""

    name: ClassVar[str] = "object_feature"
    runs_client_code: ClassVar[bool] = False

    def queries(self, conn: psycopg.Connection, table: str) -> dict[str, str]:
        return dict(snapshots.OBJECT_FEATURE)

    def fit(self, snapshot: Snapshot, limits: refit.Limits, previous: Any) -> Fitted:
        wide = refit.object_feature_table(snapshot.rows["cells"], dict(snapshot.rows["kinds"]))
        return Fitted(snapshot.table_name, refit.refit_wide(wide, limits))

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

    def queries(self, conn: psycopg.Connection, table: str) -> dict[str, str]:
        self.tables[table] = snapshots.watched_table(conn, table)
        return self.tables[table].queries(conn)

    def fit(self, snapshot: Snapshot, limits: refit.Limits, previous: Any) -> Fitted:
        table = self.tables[snapshot.table_name]
        description = {"keys": list(table.keys), "values": list(table.values), "types": table.types}
        rows, unusable = _usable(table, table.as_tuples(snapshot.rows["rows"]))
        wide, overwritten = refit.watched_table(rows, snapshot.rows["predicted"], description)
        result = refit.refit_wide(wide, limits)
        if unusable:
            counts: dict[str, int] = {}
            for _, column in unusable:
                counts[column] = counts.get(column, 0) + 1
            result.metrics["skipped_cells"] = {c: counts[c] for c in table.values if c in counts}
        # a cell ROAR wrote that now holds a value it cannot use is a client's: its provenance goes
        written = {(refit.json_key(key), column) for key, column, _ in snapshot.rows["predicted"]}
        overwritten += [(key, column) for key, column in unusable if (refit.json_key(key), column) in written]
        skip = {(refit.json_key(key), column) for key, column in unusable}
        return Fitted(snapshot.table_name, result, overwritten=overwritten, unusable=skip)

    def write(self, conn: psycopg.Connection, run: int, fitted: Fitted) -> int:
        table = self.tables[fitted.table]
        predictions.forget_overwritten(conn, table, fitted.overwritten)
        cells = [
            (key, column, round(value) if table.types[column] in INTEGER_TYPES and isinstance(value, float) else value,
             confidence)
            for key, column, value, confidence in fitted.result.predictions
            if (refit.json_key(key), column) not in fitted.unusable and _finite(table, column, value)
        ]  # fmt: skip
        return predictions.write_watched(conn, table, run, cells)


def _numeric(table: WatchedTable, column: str) -> bool:
    return table.types[column].startswith(refit.NUMERIC_TYPES)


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
