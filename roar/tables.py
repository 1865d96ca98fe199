"""One description per kind of knowledge table: its cell, its typed values, its placement (issue 24, item 1).

A knowledge table stores cells: the key columns name the cell (``cut``/``with``/``knife``), the value columns
hold what is known about it or what the learner fills in (``relation``), and every row also carries a
confidence, a source and, for some kinds, measurements beside the value. That shape was restated by the
importer, the prediction writer, the snapshot readers, the API's bodies, the Citus plan and the migrations'
functions and triggers; they now derive it from here. The SQL around a kind's cells is rendered from its spec
by ``roar.db.table_sql`` (``tests/db/test_table_sql.py`` checks the migrations installed exactly that), and
``tests/db/test_table_specs.py`` checks the table's own columns and constraints against the spec.

Pure: no database, no SQL (the SQL is rendered in ``roar.db``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    """A column and its SQL type (as ``format_type`` spells it).

    ``is_name``: a name (``cut``, ``big knife``), cleaned by ``roar.clean_name`` in bulk and normalised by
    ``roar.normalize_name`` row by row; ``is_object``: it names an object, which every write registers;
    ``nullable``: a key that may be NULL (the role of a role-less action, the other object of a single-object
    action; value columns are NULL-able always: NULL asks ROAR to fill the cell); ``plural``: the name of the
    array argument the merge and rule functions take for it (``actions``; their SQL interface).
    """

    name: str
    sql: str
    is_name: bool = False
    is_object: bool = False
    nullable: bool = False
    plural: str = ""
    doc: str = ""  # what a client sends, for the API's schema ("true / false")

    @property
    def argument(self) -> str:
        return self.plural or f"{self.name}s"


@dataclass(frozen=True)
class TableSpec:
    """A kind of knowledge table.

    ``keys`` name a cell (NULL-able keys: a role, the second object of a single-object action); ``values``
    are what the learner predicts; ``measurements`` are stored beside the value and never predicted.
    ``distribution`` is the column Citus shards the table by (docs/scaling.md). ``key_order`` is the order of the
    keys in the unique key (``<kind>_one_per_source``), when it is not theirs: writes sort their rows by it, so
    that a batch appends to the unique index and the primary key (object, id) alike (migration 0025).
    """

    kind: str
    keys: tuple[Column, ...]
    values: tuple[Column, ...]
    measurements: tuple[Column, ...] = ()
    distribution: str = "object"
    checked: tuple[str, ...] = ()  # the value columns its rules read, besides the name values (roar.<kind>_problems)
    requested: bool = True  # an observation must say its value, null to ask for a prediction (the API's bodies)
    key_order: tuple[str, ...] = ()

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

    @property
    def unique_key(self) -> tuple[str, ...]:
        """The columns of the unique key, in its order: one row per (cell, source)."""
        return (*(self.key_order or self.key_names), "source")

    @property
    def value_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.values)

    @property
    def names(self) -> tuple[Column, ...]:
        """The name columns (cleaned and normalised), keys first."""
        return tuple(c for c in (*self.keys, *self.values) if c.is_name)

    @property
    def objects(self) -> tuple[Column, ...]:
        """The columns that name objects (each write registers them in ``roar.object``)."""
        return tuple(c for c in self.keys if c.is_object)

    @property
    def problem_columns(self) -> tuple[Column, ...]:
        """The columns ``roar.<kind>_problems`` takes, one array each, in its argument order (then the sources)."""
        return (*self.keys, *(c for c in self.values if c.is_name or c.name in self.checked), SOURCE)


CONFIDENCE = Column("confidence", "real")
SOURCE = Column("source", "text")
ACTION = Column("action", "text", is_name=True)
OBJECT = Column("object", "text", is_name=True, is_object=True)
RELATION = Column("relation", "boolean", doc="true / false")

ACTION_OBJECT = TableSpec(
    "action_object",
    keys=(ACTION, Column("role", "text", is_name=True, nullable=True), OBJECT),
    values=(RELATION,),
    key_order=("object", "action", "role"),
)
OBJECT_FEATURE = TableSpec(
    "object_feature",
    keys=(OBJECT, Column("feature", "text", is_name=True)),
    values=(RELATION, Column("value", "double precision", plural="vals")),
    checked=("relation", "value"),
    requested=False,  # a feature is boolean or numeric: an observation says one of the two
)
INTERACTION = TableSpec(
    "interaction",
    keys=(ACTION, OBJECT, Column("other_object", "text", is_name=True, is_object=True, nullable=True)),
    values=(Column("effect", "text", is_name=True, doc="The effect category"),),
    measurements=(Column("details", "jsonb", plural="measurements"),),
)

SPECS: dict[str, TableSpec] = {spec.kind: spec for spec in (ACTION_OBJECT, OBJECT_FEATURE, INTERACTION)}
"""Every kind of knowledge table, by kind (what ``roar import --into`` and ``roar.refit_job.kind`` name)."""
