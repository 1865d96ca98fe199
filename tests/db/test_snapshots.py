"""Training snapshots: typed rows whose fields are their tables' specs, read in one transaction."""

from __future__ import annotations

from dataclasses import fields

import pytest

from roar import tables
from roar.db import snapshots
from roar.db.connect import connect


def names(row: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(row))


@pytest.mark.parametrize(
    ("spec", "cell", "observed"),
    [
        (tables.ACTION_OBJECT, snapshots.Affordance, snapshots.ObservedAffordance),
        (tables.INTERACTION, snapshots.InteractionCell, snapshots.ObservedInteraction),
    ],
    ids=lambda v: getattr(v, "kind", ""),
)
def test_a_cell_row_is_its_specs_keys_and_an_observation_adds_its_values(spec, cell, observed):
    assert names(cell) == spec.key_names
    assert names(observed) == (*spec.key_names, *spec.value_names, "source")


def test_a_feature_cell_is_its_specs_keys_and_values():
    assert names(snapshots.FeatureCell) == (*tables.OBJECT_FEATURE.key_names, *tables.OBJECT_FEATURE.value_names)


def test_each_kind_reads_typed_rows_by_name(db):
    with connect(db, "client", autocommit=True) as client:
        client.execute("INSERT INTO roar.action_object (action, role, object, relation) VALUES "
                       "('cut', 'with', 'knife', true), ('cut', NULL, 'apple', NULL)")  # fmt: skip
        client.execute("INSERT INTO roar.interaction (action, object, other_object, effect) VALUES "
                       "('stack', 'cup', 'ball', 'inserted-in'), ('stack', 'ball', 'cup', NULL)")  # fmt: skip
        client.execute("INSERT INTO roar.object_feature (object, feature, value) VALUES ('cup', 'mass', 0.25)")
    with connect(db, "learner") as conn:
        affordances = snapshots.read(conn, "roar.action_object", snapshots.read_action_object)
        interactions = snapshots.read(conn, "roar.interaction", snapshots.read_interaction)
        features = snapshots.read(conn, "roar.object_feature", snapshots.read_object_feature)
    assert affordances.data.observed == [snapshots.ObservedAffordance("cut", "with", "knife", True, "observed")]
    assert affordances.data.requested == [snapshots.Affordance("cut", None, "apple")]
    assert affordances.changes and interactions.changes and features.changes  # each saw its table's outbox entries
    assert interactions.data.observed == [snapshots.ObservedInteraction("stack", "cup", "ball", "inserted-in",
                                                                        "observed")]  # fmt: skip
    assert interactions.data.requested == [snapshots.InteractionCell("stack", "ball", "cup")]
    assert "stack" in {a.name for a in interactions.data.actions}
    assert snapshots.NumericFeature("cup", "mass", 0.25) in interactions.data.side.features
    assert features.data.cells == [snapshots.FeatureCell("cup", "mass", None, 0.25)]
    assert ("mass", "numeric") in {(k.name, k.kind) for k in features.data.kinds}
