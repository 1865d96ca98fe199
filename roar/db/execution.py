"""Learning from execution: what a monitored executor observed, stored as observations and logged per step.

One executed step is one call of ``roar.record_execution_step`` (migration
0014): it writes the step's observations through the merge functions
(``roar.interaction`` from the simulator with source ``sim``,
``roar.action_object`` with source ``observed``) and the step's row in
``roar.execution_step``, which says what the plan expected, what was
observed and how many observations it wrote into which table. Clients have
no other way into the log, so the count cannot claim observations no
execution wrote. A refused observation is diagnosed row by row, by the same
rules as an import.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

import psycopg

from roar.db.importer import ImportRejected, diagnose_records

# what the merge functions raise for a bad batch (an outage is not among them)
REFUSALS = (psycopg.IntegrityError, psycopg.DataError)


class StepRecord(Protocol):
    """One executed step: the plan's step, what it expected, what was observed, and the observation rows.

    A protocol, not a class of its own: the planner's frozen ``Observed`` (roar.planning.ports) is what gets
    stored. ``table`` is interaction or action_object when the step observed knowledge, else None.
    """

    @property
    def task(self) -> str: ...
    @property
    def step(self) -> int: ...
    @property
    def action(self) -> str: ...
    @property
    def expected(self) -> str | None: ...
    @property
    def observed(self) -> str: ...
    @property
    def deviated(self) -> bool: ...
    @property
    def table(self) -> str | None: ...
    @property
    def rows(self) -> Sequence[Mapping[str, object]]: ...


def record_step(conn: psycopg.Connection, execution: uuid.UUID, record: StepRecord) -> None:
    """Store the step's observations and its log row together and commit, or write nothing (ImportRejected)."""
    if bool(record.rows) != (record.table is not None):
        raise ValueError("a step names its knowledge table exactly when it has observations")
    rows = [dict(row) for row in record.rows]
    with conn.transaction():
        try:
            with conn.transaction():
                # another client may have logged this execution's step first: the observations still count, and
                # the executor goes on (it only appends, it never reads its own log)
                conn.execute(
                    "SELECT roar.record_execution_step(%s, %s, %s, %s, %s, %s, %s, %s, %s::jsonb)",
                    (execution, record.task, record.step, record.action, record.expected, record.observed,
                     record.deviated, None if record.table is None else f"roar.{record.table}",
                     json.dumps(rows) if rows else None),
                )  # fmt: skip
        except REFUSALS as refused:
            raise _rejected(conn, record, rows, refused) from refused
    conn.commit()  # the log row is the step's account: it must not wait for whatever the caller does next


def _rejected(conn: psycopg.Connection, record: StepRecord, rows: list[dict], refused: psycopg.Error) -> ImportRejected:
    """Every problem of the step's observations, numbered from 1, by the rules the merge applied."""
    assert record.table is not None  # a step without observations has nothing to refuse
    problems = []
    if record.table != "tower_context":  # a removal has no import rules of its own: the function's message says it
        problems = diagnose_records(conn, rows, record.table, list(range(1, len(rows) + 1)))
    if not problems:
        problems = [(0, f"database rejected the rows: {refused.diag.message_primary or refused}")]
    return ImportRejected(Path(f"step {record.step}"), problems)


def observations_from_execution(conn: psycopg.Connection) -> dict[str, int]:
    """Per knowledge table, how many observations executed steps wrote (``roar status``; a client-written log
    can claim more than the table holds, so the caller bounds it by the observed count)."""
    rows = conn.execute(
        "SELECT table_name, sum(observations) FROM roar.execution_step WHERE observations > 0 GROUP BY 1"
    ).fetchall()
    return {table: int(n) for table, n in rows}


def steps(conn: psycopg.Connection, execution: uuid.UUID) -> list[tuple[int, str, str | None, str, bool]]:
    """(step, action, expected, observed, deviated) of one execution, in order."""
    return conn.execute(
        "SELECT step, action, expected, observed, deviated FROM roar.execution_step WHERE execution = %s ORDER BY step",
        (execution,),
    ).fetchall()
