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

from dataclasses import dataclass, field

import psycopg
from psycopg import sql

from roar.db.connect import reset_settings


@dataclass
class Snapshot:
    """What one refit trains on, read in a single REPEATABLE READ transaction."""

    table_name: str
    changes: list[int]  # the pending outbox entries the read saw (roar.change.id)
    rows: dict[str, list[tuple]] = field(default_factory=dict)


def read(conn: psycopg.Connection, table_name: str, queries: dict[str, str]) -> Snapshot:
    """Run ``queries`` (name → SQL) in one REPEATABLE READ transaction, after reading the pending outbox entries."""
    conn.rollback()
    conn.isolation_level = psycopg.IsolationLevel.REPEATABLE_READ
    try:
        with conn.transaction():
            pending = conn.execute(
                "SELECT id FROM roar.change WHERE table_name = %s AND processed_run IS NULL", (table_name,)
            ).fetchall()
            result = Snapshot(table_name, [int(i) for (i,) in pending])
            for name, query in queries.items():
                result.rows[name] = conn.execute(query).fetchall()
                reset_settings(conn)  # a watched table's policies are its owner's code
    finally:
        conn.isolation_level = None
    reset_settings(conn)
    conn.commit()
    return result


# numeric object features, the side information of every relation table
FEATURES = (
    "SELECT object, feature, avg(value) FROM roar.object_feature "
    "WHERE value IS NOT NULL AND source <> 'predicted' GROUP BY 1, 2"
)

# every category of every object (the closure): side features of the relation tables
CATEGORIES = "SELECT object, category FROM roar.object_category_closure"
# the roles that take objects of a category, and the objects that may fill them
ROLE_TYPES = (
    "SELECT r.action, r.role, array_agg(c.object) FILTER (WHERE c.object IS NOT NULL) "
    "FROM roar.role_category r LEFT JOIN roar.object_category_closure c ON c.category = r.category "
    "GROUP BY r.action, r.role"
)

ACTION_OBJECT = {  # the stored cells only: roar.affordance also answers every cell from the served factorisation
    "observed": "SELECT object, action, role, relation, source FROM roar.affordance_stored "
    "WHERE provenance = 'observed'",
    "requested": "SELECT DISTINCT object, action, role FROM roar.affordance_stored WHERE provenance <> 'observed'",
    "features": FEATURES,
    "categories": CATEGORIES,
    "role_types": ROLE_TYPES,
}

INTERACTION = {
    # one effect per cell: the observation with the largest total confidence
    "observed": (
        "SELECT DISTINCT ON (action, object, other_object) action, object, other_object, effect, source "
        "FROM (SELECT action, object, other_object, effect, sum(coalesce(confidence, 1)) AS weight, "
        "             CASE WHEN count(DISTINCT source) = 1 THEN min(source) ELSE 'mixed' END AS source "
        "      FROM roar.interaction WHERE source <> 'predicted' AND effect IS NOT NULL "
        "      GROUP BY 1, 2, 3, 4) v "
        "ORDER BY action, object, other_object, weight DESC, effect"
    ),
    "requested": (
        "SELECT DISTINCT i.action, i.object, i.other_object FROM roar.interaction i "
        "WHERE i.effect IS NULL AND NOT EXISTS (SELECT 1 FROM roar.interaction o WHERE o.action = i.action "
        "AND o.object = i.object AND o.other_object IS NOT DISTINCT FROM i.other_object "
        "AND o.source <> 'predicted' AND o.effect IS NOT NULL)"
    ),
    "actions": "SELECT name, arity, effects, roles FROM roar.action WHERE cardinality(effects) > 0",
    "features": FEATURES,
    "categories": CATEGORIES,
    "role_types": ROLE_TYPES,
}

OBJECT_FEATURE = {
    "cells": (
        "SELECT object, feature, bool_or(relation) FILTER (WHERE source <> 'predicted'), "
        "avg(value) FILTER (WHERE source <> 'predicted') FROM roar.object_feature GROUP BY 1, 2"
    ),
    "kinds": "SELECT name, kind FROM roar.feature",
}


@dataclass(frozen=True)
class WatchedTable:
    """A user table ROAR keeps filled (``roar.watch``): its key columns, value columns and their SQL types."""

    name: str
    oid: int  # how the learner names it: a name would need the table's schema, an oid does not
    keys: tuple[str, ...]
    values: tuple[str, ...]
    types: dict[str, str]

    def queries(self, conn: psycopg.Connection) -> dict[str, str]:
        """The snapshot of the table's rows (as JSON objects) and of the cells ROAR wrote into it.

        The rows are read through ``roar.read_watched``, as ``roar_filler``:
        the learner itself has no right on a user's table, so nothing the
        table's owner attached to it (triggers, policies) runs as the learner.
        """
        literal = sql.Literal(self.name).as_string(conn)
        return {
            "rows": f"SELECT r FROM roar.read_watched({int(self.oid)}::oid::regclass) AS r",
            "predicted": f"SELECT row_key, column_name, value FROM roar.cell_prediction WHERE table_name = {literal}",
        }

    def as_tuples(self, rows: list[tuple[dict]]) -> list[tuple]:
        """The JSON rows of :meth:`queries` as tuples of the key columns, then the value columns."""
        columns = [*self.keys, *self.values]
        return [tuple(row[c] for c in columns) for (row,) in rows]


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
