"""Stack effects for the tower planner: per ordered pair, the observed effect, else ROAR's prediction.

Observed cells follow the rule the learner trains on (``roar.db.snapshots``:
one effect per cell, the one with the largest total confidence of its
observations); its confidence here is that share of the cell's total, 1 when
every observation agrees. A cell without observations gives its predicted
row, with the learner's calibrated confidence.
"""

from __future__ import annotations

from collections.abc import Sequence

import psycopg

STACK_EFFECTS = """
WITH observed AS (
    SELECT object, other_object, effect, sum(coalesce(confidence, 1)) AS weight
    FROM roar.interaction
    WHERE action = 'stack' AND source <> 'predicted' AND effect IS NOT NULL
      AND object = ANY (%(objects)s) AND other_object = ANY (%(objects)s)
    GROUP BY 1, 2, 3),
chosen AS (
    SELECT DISTINCT ON (object, other_object) object, other_object, effect,
           weight / sum(weight) OVER (PARTITION BY object, other_object) AS share
    FROM observed
    ORDER BY object, other_object, weight DESC, effect)
SELECT object, other_object, effect, share, 'observed' FROM chosen
UNION ALL
SELECT p.object, p.other_object, p.effect, p.confidence, 'predicted'
FROM roar.interaction p
WHERE p.action = 'stack' AND p.source = 'predicted' AND p.effect IS NOT NULL
  AND p.object = ANY (%(objects)s) AND p.other_object = ANY (%(objects)s)
  AND NOT EXISTS (SELECT 1 FROM chosen c WHERE c.object = p.object AND c.other_object = p.other_object)
"""


def stack_effects(conn: psycopg.Connection, objects: Sequence[str]) -> dict[tuple[str, str], tuple[str, float, str]]:
    """(below, above) → (effect, confidence, observed | predicted) for the ordered pairs of ``objects`` ROAR knows."""
    rows = conn.execute(STACK_EFFECTS, {"objects": list(objects)}).fetchall()
    conn.commit()  # a read: leave no transaction open while the caller acts on it (the tower executes between reads)
    return {(below, above): (effect, float(p), provenance) for below, above, effect, p, provenance in rows}
