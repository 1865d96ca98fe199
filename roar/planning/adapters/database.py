"""The :class:`~roar.planning.ports.Knowledge` port on a ROAR database connection."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import psycopg

from roar.db import predicates
from roar.planning.ports import Answer, Cell


class DatabaseKnowledge:
    def __init__(self, conn: psycopg.Connection) -> None:
        self.conn = conn

    def cells(self) -> Mapping[str, Cell]:
        return {row.name.lower(): Cell(row.name, row.action, row.role) for row in predicates.predicate_rows(self.conn)}

    def answers(
        self, objects: Sequence[str], cells: Sequence[tuple[str, str | None]]
    ) -> Mapping[tuple[str, str, str | None], Answer]:
        found = predicates.affordance_answers(self.conn, objects, cells)
        return {key: Answer(p, provenance) for key, (p, provenance) in found.items()}
