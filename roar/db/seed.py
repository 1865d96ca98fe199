"""Load the seed knowledge transcribed from the source document (see roar/data/README.md)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Protocol

import psycopg

from roar.db.importer import ImportResult, import_file, import_records
from roar.db.predicates import load_predicates, predicate_map

DATA_DIR = Path(__file__).resolve().parent.parent / "data"

# file, target table, source
SEED_FILES: tuple[tuple[str, str, str], ...] = (
    ("table_3_1.tsv", "action_object", "planner"),
    ("web_mined_sample.tsv", "action_object", "mined"),
)


PREDICATES_FILE = DATA_DIR / "salad_predicates.tsv"
NEGATIVES_FILE = DATA_DIR / "salad_negatives.tsv"


def load_seed_knowledge(conn: psycopg.Connection) -> list[ImportResult]:
    """Import Table 3.1 and the web-mined sample, and the salad's planning predicates; idempotent."""
    results = [import_file(conn, DATA_DIR / name, into, source) for name, into, source in SEED_FILES]
    load_predicates(conn, PREDICATES_FILE)
    return results


def load_negatives(conn: psycopg.Connection) -> ImportResult:
    """The common-sense negatives for the salad's objects (not from the seed; see roar/data/README.md)."""
    return import_file(conn, NEGATIVES_FILE, "action_object")


class Fact(Protocol):
    """A planning literal such as K(cutWith(knife)) or K(!cutObj(spoon)) (roar.planning.model.Literal)."""

    @property
    def predicate(self) -> str: ...
    @property
    def args(self) -> tuple[str, ...]: ...
    @property
    def positive(self) -> bool: ...


def import_planner_facts(conn: psycopg.Connection, name: str, facts: Iterable[Fact]) -> ImportResult:
    """Module B of the seed's Figure 2.1: a planning problem's affordance facts become observations (planner).

    Only facts whose predicate ``roar.predicate`` maps to an (action, role)
    cell are affordances; relations and status (on, in, free) are not ROAR's.
    """
    mapping = predicate_map(conn)
    records = []
    for fact in facts:
        cell = mapping.get(fact.predicate.lower())
        if cell is None:
            continue
        if len(fact.args) != 1:
            raise ValueError(f"affordance predicate {fact.predicate} must have one argument, got {fact.args}")
        records.append({"action": cell.action, "role": cell.role, "object": fact.args[0], "relation": fact.positive,
                        "predicate": cell.name})  # fmt: skip
    if not records:
        raise ValueError(f"problem {name} has no fact whose predicate ROAR maps (see roar.predicate)")
    return import_records(conn, records, "action_object", "planner", label=name)
