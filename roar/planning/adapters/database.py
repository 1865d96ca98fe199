"""The planner's ports on a ROAR database connection: knowledge, stack effects, write-back, freshness."""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import psycopg

from roar import ranking
from roar.db import catalog, context, effects, execution, predicates
from roar.planning.adapters.learned import LearnedContext
from roar.planning.context import Context, ContextEffects, ContextObservation
from roar.planning.ports import Answer, Cell, EffectAnswer, Observed, ReplacementError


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


class DatabaseReplacements:
    """The Replacements port answered in-process, from this connection, by the same service as the REST API.

    ``roar plan --scene`` asks this one: no HTTP server is started to ask ROAR about its own database.
    """

    def __init__(self, conn: psycopg.Connection) -> None:
        self.reads = catalog.ReplacementReads(conn)

    def ask(self, missing: str, required: Sequence[Cell], candidates: Sequence[str], min_confidence: float) -> Any:
        query = ranking.Query(missing, [(c.action, c.role) for c in required], list(candidates), min_confidence)
        try:
            resolved = ranking.resolve(query, self.reads.clean(ranking.spellings(query)), self.reads.known_objects())
            rows: dict[str, list] = {name: [] for name in ranking.to_load(resolved)}
            for row in self.reads.cells_of_objects(list(rows)):
                rows[row["object"]].append(row)
            knowledge = {name: ranking.ObjectKnowledge.from_rows(found) for name, found in rows.items()}
            return ranking.answer(resolved, knowledge, self.reads.action_roles())
        except ranking.QueryError as exc:
            raise ReplacementError(str(exc)) from exc
        finally:
            self.reads.end()


class DatabaseEffects:
    def __init__(self, conn: psycopg.Connection) -> None:
        self.conn = conn

    def stack_effects(self, objects: Sequence[str]) -> Mapping[tuple[str, str], EffectAnswer]:
        found = effects.stack_effects(self.conn, objects)
        return {pair: EffectAnswer(*answer) for pair, answer in found.items()}


class DatabaseWriteBack:
    """Every step of one execution (one id, ``execution``) into roar.execution_step, its observations beside it."""

    def __init__(self, conn: psycopg.Connection, execution_id: uuid.UUID | None = None) -> None:
        self.conn = conn
        self.execution = execution_id or uuid.uuid4()
        self.steps = 0  # recorded and committed: what an interrupted run has kept

    def record(self, observed: Observed) -> None:
        execution.record_step(self.conn, self.execution, observed)
        self.steps += 1


class DatabaseFreshness:
    """Waits on roar.freshness: fresh when none of ``tables`` has a change that no finished refit covers."""

    def __init__(self, conn: psycopg.Connection, tables: Sequence[str], every: float = 0.1) -> None:
        self.conn = conn
        self.tables = set(tables)
        self.every = every

    def wait(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            pending = sum(n for table, n, _ in catalog.freshness(self.conn) if table in self.tables)
            self.conn.commit()  # each poll sees the latest refit
            if pending == 0:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(self.every)


class DatabaseContext:
    """Context effects from roar.tower_context: observed ones, and (``learn``) a context learner fitted on them.

    Called with the objects of a (re-)plan, it reads what is stored now, so a re-plan sees the step just
    written back. The learner is fitted on every stored release (it generalises over objects by their
    features); refitted only when the stored releases changed.
    """

    def __init__(self, conn: psycopg.Connection, learn: bool = True) -> None:
        self.conn = conn
        self.learn = learn
        self._fitted: tuple[int, LearnedContext | None] = (-1, None)

    def __call__(self, objects: Sequence[str]) -> ContextEffects:
        seen = [ContextObservation(Context(top, support, levels), above, effect)
                for top, support, levels, above, effect in context.stack_contexts(self.conn)]  # fmt: skip
        return ContextEffects(seen, self._learned(seen) if self.learn else None)

    def _learned(self, seen: list[ContextObservation]) -> LearnedContext | None:
        if self._fitted[0] != len(seen):
            names = sorted({n for o in seen for n in (o.context.top, o.context.support, o.above) if n is not None})
            pair = DatabaseEffects(self.conn).stack_effects(names)
            self._fitted = (len(seen), LearnedContext.fit(seen, pair, context.object_features(self.conn)))
        return self._fitted[1]
