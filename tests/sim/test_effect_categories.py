"""The simulator's effect categories are the ones the database declares for each action.

The simulator may not ask the database (it imports nothing above it), so the
two lists live apart; this test is what keeps them one rule.
"""

from __future__ import annotations

from roar.db.connect import connect
from roar.sim.effects import EFFECTS


def test_the_database_declares_exactly_the_simulators_categories(db):
    with connect(db, "client") as conn:
        declared = dict(conn.execute("SELECT name, effects FROM roar.action WHERE name = ANY(%s)", (list(EFFECTS),)))
    assert {action: sorted(effects) for action, effects in declared.items()} == {
        action: sorted(effects) for action, effects in EFFECTS.items()
    }
