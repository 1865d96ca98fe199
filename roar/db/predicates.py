"""Planning predicates in ROAR: the predicate ↔ (action, role) mapping, and affordance answers for objects."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import psycopg

from roar.db.connect import scalar


class Predicate(NamedTuple):
    name: str
    action: str
    role: str | None


def predicate_rows(conn: psycopg.Connection) -> list[Predicate]:
    """The planning predicates ROAR maps to (action, role) cells (``roar.predicate``)."""
    return [Predicate(*row) for row in conn.execute("SELECT name, action, role FROM roar.predicate")]


def predicate_map(conn: psycopg.Connection) -> dict[str, Predicate]:
    """The same, keyed by lower-case name (the seed spells PPObj and PPobj)."""
    return {row.name.lower(): row for row in predicate_rows(conn)}


def load_predicates(conn: psycopg.Connection, path: Path) -> int:
    """Register a TSV of (predicate, action, role); a cell or name already mapped is left as it is."""
    with Path(path).open(encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle, delimiter="\t")
        rows = [(r["predicate"].strip(), r["action"], r["role"] or None) for r in reader]
    # as the merges' role (migration 0016): under Citus two roles writing registries in one transaction deadlock
    with conn.transaction():
        added = scalar(
            conn,
            "SELECT roar.merge_predicates(%s::text[], %s::text[], %s::text[], remap => false)",
            ([n for n, _, _ in rows], [a for _, a, _ in rows], [r for _, _, r in rows]),
        )
    return added


def affordance_answers(
    conn: psycopg.Connection, objects: Sequence[str], cells: Sequence[tuple[str, str | None]]
) -> dict[tuple[str, str, str | None], tuple[float, str]]:
    """(object, action, role) → (p_true, provenance) from roar.affordance, for the given objects and cells."""
    if not objects or not cells:
        return {}
    rows = conn.execute(
        "SELECT object, action, role, p_true, provenance FROM roar.affordance "
        "WHERE object = ANY (ARRAY(SELECT roar.clean_name(o) FROM unnest(%s::text[]) AS o)) "
        "AND (action, coalesce(role, '')) IN (SELECT * FROM unnest(%s::text[], %s::text[])) AND p_true IS NOT NULL",
        (list(objects), [a for a, _ in cells], [r or "" for _, r in cells]),
    ).fetchall()
    return {(o, a, r): (float(p), prov) for o, a, r, p, prov in rows}
