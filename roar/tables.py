"""One description per kind of knowledge table: its cell, its typed values, its placement (issue 24, item 1).

A knowledge table stores cells: the key columns name the cell (``cut``/``with``/``knife``), the value columns
hold what is known about it or what the learner fills in (``relation``), and every row also carries a
confidence, a source and, for some kinds, measurements beside the value. Before this module that shape was
restated by the importer, the prediction writer, the Citus plan and the migrations' trigger definitions;
they now read it from here, and ``tests/db/test_table_specs.py`` checks that what the migrations installed
(the outbox triggers, the merge functions' arguments, the cell's unique constraint) is what these specs say.

Pure: no database, no SQL executed (the SQL it renders is text for ``roar.db``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    """A column and its SQL type (as ``format_type`` spells it)."""

    name: str
    sql: str


@dataclass(frozen=True)
class TableSpec:
    """A kind of knowledge table.

    ``keys`` name a cell (NULL-able keys: a role, the second object of a single-object action); ``values``
    are what the learner predicts; ``measurements`` are stored beside the value and never predicted.
    ``distribution`` is the column Citus shards the table by (docs/scaling.md).
    """

    kind: str
    keys: tuple[Column, ...]
    values: tuple[Column, ...]
    measurements: tuple[Column, ...] = ()
    distribution: str = "object"

    @property
    def table(self) -> str:
        return f"roar.{self.kind}"

    @property
    def key_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.keys)

    @property
    def merge_columns(self) -> tuple[Column, ...]:
        """The columns ``roar.merge_<kind>`` takes, one array each, in its argument order (migration 0004)."""
        return (*self.keys, *self.values, CONFIDENCE, SOURCE, *self.measurements)

    def change_trigger(self, op: str) -> str:
        """The outbox trigger for ``op`` (INSERT, UPDATE, DELETE) as ``pg_get_triggerdef`` prints it: one
        statement-level insert into ``roar.change`` per statement, from its transition table."""
        rows = "OLD" if op == "DELETE" else "NEW"
        arguments = ", ".join(f"'{name}'" for name in ("skip_predicted", *self.key_names))
        return (
            f"CREATE TRIGGER {self.kind}_change_{op.lower()} AFTER {op} ON {self.table} "
            f"REFERENCING {rows} TABLE AS changed_rows FOR EACH STATEMENT "
            f"EXECUTE FUNCTION roar.record_change({arguments})"
        )


CONFIDENCE = Column("confidence", "real")
SOURCE = Column("source", "text")

ACTION_OBJECT = TableSpec(
    "action_object",
    keys=(Column("action", "text"), Column("role", "text"), Column("object", "text")),
    values=(Column("relation", "boolean"),),
)
OBJECT_FEATURE = TableSpec(
    "object_feature",
    keys=(Column("object", "text"), Column("feature", "text")),
    values=(Column("relation", "boolean"), Column("value", "double precision")),
)
INTERACTION = TableSpec(
    "interaction",
    keys=(Column("action", "text"), Column("object", "text"), Column("other_object", "text")),
    values=(Column("effect", "text"),),
    measurements=(Column("details", "jsonb"),),
)

SPECS: dict[str, TableSpec] = {spec.kind: spec for spec in (ACTION_OBJECT, OBJECT_FEATURE, INTERACTION)}
"""Every kind of knowledge table, by kind (what ``roar import --into`` and ``roar.refit_job.kind`` name)."""
