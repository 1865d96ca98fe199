"""SQL of training snapshots: what one refit trains on, read in a single REPEATABLE READ transaction.

The snapshot also reads, first and in the same transaction, the ids of the
table's pending outbox entries, so the guarded write can mark exactly the
entries the training saw (:func:`roar.db.predictions.finish_write`): an entry
committed during training stays pending and triggers the next refit.

Ids, not PostgreSQL's transaction ids: under Citus every node has its own
transaction ids and snapshots, and the outbox is distributed beside the
knowledge. Citus reads co-located shards of one transaction over one
connection, so each shard's outbox entries and knowledge rows come from that
worker's one snapshot; "seen" stays exact per shard, which is all the marking
needs. On one node it is the same set ``pg_visible_in_snapshot`` gave.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Generic, TypeVar

import psycopg
from psycopg import sql
from psycopg.rows import class_row

from roar import tables
from roar.db.connect import reset_settings

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class Snapshot(Generic[T]):
    """What one refit trains on, read in a single REPEATABLE READ transaction: ``data``, typed by its kind."""

    table_name: str
    changes: list[int]  # the pending outbox entries the read saw (roar.change.id)
    data: T


class Fetch:
    """Runs one query of a snapshot, its rows as ``row`` instances built by column name (``psycopg``'s
    ``class_row``): a query and its row type disagree loudly, never by a position."""

    def __init__(self, conn: psycopg.Connection) -> None:
        self.conn = conn

    def __call__(self, query: str, row: type[R]) -> list[R]:
        with self.conn.cursor(row_factory=class_row(row)) as cursor:
            rows = cursor.execute(query).fetchall()
        reset_settings(self.conn)  # a watched table's policies are its owner's code
        return rows


Reader = Callable[[Fetch], T]  # a kind's queries, run in the snapshot's transaction


def read(conn: psycopg.Connection, table_name: str, reader: Reader[T]) -> Snapshot[T]:
    """Run ``reader`` in one REPEATABLE READ transaction, after reading the pending outbox entries."""
    conn.rollback()
    conn.isolation_level = psycopg.IsolationLevel.REPEATABLE_READ
    try:
        with conn.transaction():
            pending = conn.execute(
                "SELECT id FROM roar.change WHERE table_name = %s AND processed_run IS NULL", (table_name,)
            ).fetchall()
            result = Snapshot(table_name, [int(i) for (i,) in pending], reader(Fetch(conn)))
    finally:
        conn.isolation_level = None
    reset_settings(conn)
    conn.commit()
    return result


def _columns(row: type) -> str:
    """A row type's fields as a select list: the query asks for exactly what the row holds."""
    return ", ".join(f.name for f in fields(row))


# ------------------------------------------------------------------ the side information of relation tables
@dataclass(frozen=True, slots=True)
class NumericFeature:
    """An object's numeric feature (the mean of its observations)."""

    object: str
    feature: str
    value: float


@dataclass(frozen=True, slots=True)
class ObjectCategory:
    """A category of an object, or one above it (the closure)."""

    object: str
    category: str


@dataclass(frozen=True, slots=True)
class RoleType:
    """A role that takes objects of a category, and the objects that may fill it (None: no object yet)."""

    action: str
    role: str | None
    objects: list[str] | None


@dataclass(frozen=True)
class SideInformation:
    features: list[NumericFeature]
    categories: list[ObjectCategory]
    role_types: list[RoleType]


# numeric object features, the side information of every relation table
FEATURES = (
    "SELECT object, feature, avg(value) AS value FROM roar.object_feature "
    "WHERE value IS NOT NULL AND source <> 'predicted' GROUP BY 1, 2"
)
# every category of every object (the closure): side features of the relation tables
CATEGORIES = "SELECT object, category FROM roar.object_category_closure"
# the roles that take objects of a category, and the objects that may fill them
ROLE_TYPES = (
    "SELECT r.action, r.role, array_agg(c.object) FILTER (WHERE c.object IS NOT NULL) AS objects "
    "FROM roar.role_category r LEFT JOIN roar.object_category_closure c ON c.category = r.category "
    "GROUP BY r.action, r.role"
)


def side_information(fetch: Fetch) -> SideInformation:
    return SideInformation(fetch(FEATURES, NumericFeature), fetch(CATEGORIES, ObjectCategory),
                           fetch(ROLE_TYPES, RoleType))  # fmt: skip


# ------------------------------------------------------------------ the cells of the knowledge tables
# Their fields are the keys and values of their tables' specs (roar.tables; tests/db/test_snapshots.py checks it).
@dataclass(frozen=True, slots=True)
class Affordance:
    """A cell of ``roar.action_object``."""

    action: str
    role: str | None
    object: str


@dataclass(frozen=True, slots=True)
class ObservedAffordance(Affordance):
    relation: bool
    source: str


@dataclass(frozen=True)
class AffordanceSnapshot:
    observed: list[ObservedAffordance]
    requested: list[Affordance]
    side: SideInformation


def _observed(spec: tables.TableSpec) -> str:
    """A relation table's observed cells in the served view's terms: the stored cells only (the view also
    answers every cell from the served factorisation)."""
    return f"SELECT {', '.join((*spec.key_names, *spec.value_names))}, source FROM roar.affordance_stored " \
        "WHERE provenance = 'observed'"  # fmt: skip


def read_action_object(fetch: Fetch) -> AffordanceSnapshot:
    spec = tables.ACTION_OBJECT
    keys = ", ".join(spec.key_names)
    requested = f"SELECT DISTINCT {keys} FROM roar.affordance_stored WHERE provenance <> 'observed'"
    return AffordanceSnapshot(fetch(_observed(spec), ObservedAffordance), fetch(requested, Affordance),
                              side_information(fetch))  # fmt: skip


@dataclass(frozen=True, slots=True)
class InteractionCell:
    """A cell of ``roar.interaction``."""

    action: str
    object: str
    other_object: str | None


@dataclass(frozen=True, slots=True)
class ObservedInteraction(InteractionCell):
    effect: str
    source: str


@dataclass(frozen=True, slots=True)
class EffectAction:
    """An action with effects: its arity (2: a pair of objects), its effects and its roles."""

    name: str
    arity: int
    effects: list[str]
    roles: list[str]


@dataclass(frozen=True)
class InteractionSnapshot:
    observed: list[ObservedInteraction]
    requested: list[InteractionCell]
    actions: list[EffectAction]
    side: SideInformation


def read_interaction(fetch: Fetch) -> InteractionSnapshot:
    keys = ", ".join(tables.INTERACTION.key_names)
    # one effect per cell: the observation with the largest total confidence
    observed = (
        f"SELECT DISTINCT ON ({keys}) {keys}, effect, source "
        f"FROM (SELECT {keys}, effect, sum(coalesce(confidence, 1)) AS weight, "
        "             CASE WHEN count(DISTINCT source) = 1 THEN min(source) ELSE 'mixed' END AS source "
        "      FROM roar.interaction WHERE source <> 'predicted' AND effect IS NOT NULL "
        f"      GROUP BY {keys}, effect) v "
        f"ORDER BY {keys}, weight DESC, effect"
    )
    requested = (
        f"SELECT DISTINCT {', '.join(f'i.{k}' for k in tables.INTERACTION.key_names)} FROM roar.interaction i "
        "WHERE i.effect IS NULL AND NOT EXISTS (SELECT 1 FROM roar.interaction o WHERE o.action = i.action "
        "AND o.object = i.object AND o.other_object IS NOT DISTINCT FROM i.other_object "
        "AND o.source <> 'predicted' AND o.effect IS NOT NULL)"
    )
    actions = f"SELECT {_columns(EffectAction)} FROM roar.action WHERE cardinality(effects) > 0"
    return InteractionSnapshot(fetch(observed, ObservedInteraction), fetch(requested, InteractionCell),
                               fetch(actions, EffectAction), side_information(fetch))  # fmt: skip


@dataclass(frozen=True, slots=True)
class FeatureCell:
    """A cell of ``roar.object_feature`` and what its observations say (None: nothing observed)."""

    object: str
    feature: str
    relation: bool | None
    value: float | None


@dataclass(frozen=True, slots=True)
class FeatureKind:
    name: str
    kind: str  # boolean or numeric


@dataclass(frozen=True)
class FeatureSnapshot:
    cells: list[FeatureCell]
    kinds: list[FeatureKind]


def read_object_feature(fetch: Fetch) -> FeatureSnapshot:
    spec = tables.OBJECT_FEATURE
    observed = ", ".join(f"{_aggregate(c)}({c.name}) FILTER (WHERE source <> 'predicted') AS {c.name}"
                         for c in spec.values)  # fmt: skip
    keys = ", ".join(spec.key_names)
    cells = f"SELECT {keys}, {observed} FROM {spec.table} GROUP BY {keys}"
    return FeatureSnapshot(fetch(cells, FeatureCell), fetch(f"SELECT {_columns(FeatureKind)} FROM roar.feature",
                                                            FeatureKind))  # fmt: skip


def _aggregate(column: tables.Column) -> str:
    """How the observations of one cell combine: any true for a boolean, the mean for a number."""
    return "bool_or" if column.sql == "boolean" else "avg"


# ------------------------------------------------------------------ watched tables
@dataclass(frozen=True, slots=True)
class WatchedRow:
    """A watched table's row as a JSON object (its owner's columns, whatever they are)."""

    r: dict[str, Any]


@dataclass(frozen=True, slots=True)
class CellPrediction:
    """A cell of a watched table ROAR wrote, and the value it wrote (``roar.cell_prediction``)."""

    row_key: dict[str, Any]
    column_name: str
    value: Any


@dataclass(frozen=True)
class WatchedSnapshot:
    rows: list[WatchedRow]
    predicted: list[CellPrediction]


@dataclass(frozen=True)
class WatchedTable:
    """A user table ROAR keeps filled (``roar.watch``): its key columns, value columns and their SQL types."""

    name: str
    oid: int  # how the learner names it: a name would need the table's schema, an oid does not
    keys: tuple[str, ...]
    values: tuple[str, ...]
    types: dict[str, str]

    def reader(self, conn: psycopg.Connection) -> Reader[WatchedSnapshot]:
        """The snapshot of the table's rows (as JSON objects) and of the cells ROAR wrote into it.

        The rows are read through ``roar.read_watched``, as ``roar_filler``:
        the learner itself has no right on a user's table, so nothing the
        table's owner attached to it (triggers, policies) runs as the learner.
        """
        literal = sql.Literal(self.name).as_string(conn)
        rows = f"SELECT r FROM roar.read_watched({int(self.oid)}::oid::regclass) AS r"
        predicted = f"SELECT {_columns(CellPrediction)} FROM roar.cell_prediction WHERE table_name = {literal}"
        return lambda fetch: WatchedSnapshot(fetch(rows, WatchedRow), fetch(predicted, CellPrediction))

    def as_tuples(self, rows: list[WatchedRow]) -> list[tuple]:
        """The JSON rows of :meth:`reader` as tuples of the key columns, then the value columns."""
        columns = [*self.keys, *self.values]
        return [tuple(row.r[c] for c in columns) for row in rows]


def watched_table(conn: psycopg.Connection, table_name: str) -> WatchedTable:
    """The description of a watched table (its keys, value columns and their types). Commits."""
    row = conn.execute(
        "SELECT relation::oid, key_columns, value_columns FROM roar.watched_table WHERE table_name = %s",
        (table_name,),
    ).fetchone()
    if row is None:
        conn.commit()
        raise LookupError(f"{table_name} is not watched")
    oid, keys, values = row
    types: dict[str, str] = dict(
        conn.execute(
            "SELECT attname, format_type(atttypid, atttypmod) FROM pg_attribute WHERE attrelid = %s AND attnum > 0",
            (oid,),
        ).fetchall()
    )
    conn.commit()
    return WatchedTable(table_name, int(oid), tuple(keys), tuple(values), types)
