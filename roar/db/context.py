"""What executed tower steps told beyond their pairs (roar.tower_context, migration 0018), for the planner.

The rows are written only by ``roar.record_execution_step`` (:mod:`roar.db.execution`), each with the
execution and step that observed it; this module reads them back, with the objects' perception features
the context learner takes as inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import psycopg

STACK_CONTEXTS = """
SELECT top, support, levels, other_object, effect FROM roar.tower_context
WHERE action = 'stack' AND top = ANY (%(objects)s) AND other_object = ANY (%(objects)s)
ORDER BY id
"""

ALL_STACK_CONTEXTS = "SELECT top, support, levels, other_object, effect FROM roar.tower_context WHERE action = 'stack'"

FEATURES = """
SELECT object, feature, value FROM roar.object_feature
WHERE value IS NOT NULL AND source <> 'predicted' AND (%(objects)s::text[] IS NULL OR object = ANY (%(objects)s))
"""


def stack_contexts(
    conn: psycopg.Connection, objects: Sequence[str] | None = None
) -> list[tuple[str, str | None, int, str, str]]:
    """(top, support, levels, released, effect) of every executed release (onto towers of ``objects``, if given)."""
    if objects is None:
        rows = conn.execute(ALL_STACK_CONTEXTS).fetchall()
    else:
        rows = conn.execute(STACK_CONTEXTS, {"objects": list(objects)}).fetchall()
    conn.commit()  # a read: no transaction stays open while the tower executes
    return [(top, support, int(levels), above, effect) for top, support, levels, above, effect in rows]


def object_features(conn: psycopg.Connection, objects: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Each object's observed numeric features, as one vector in the order of the feature names (0 if missing)."""
    rows = conn.execute(FEATURES, {"objects": None if objects is None else list(objects)}).fetchall()
    conn.commit()
    names = sorted({feature for _, feature, _ in rows})
    column = {name: j for j, name in enumerate(names)}
    found: dict[str, np.ndarray] = {}
    for obj, feature, value in rows:
        found.setdefault(obj, np.zeros(len(names)))[column[feature]] = float(value)
    return found
