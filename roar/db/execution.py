"""Learning from execution: what a monitored executor observed, stored as observations and logged per step.

One executed step is one transaction: its observations go through the same
importer as files and the API (``roar.interaction`` from the simulator with
source ``sim``, ``roar.action_object`` with source ``observed``), and its
row in ``roar.execution_step`` (migration 0011) says what the plan expected,
what was observed and how many observations it wrote into which table.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from typing import Protocol

import psycopg

from roar.db.importer import import_records

SOURCES = {"interaction": "sim", "action_object": "observed"}  # who observed: the simulator, or an executor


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
    with conn.transaction():
        if record.table is not None:
            import_records(conn, list(record.rows), record.table, SOURCES[record.table], label=f"step {record.step}")
        conn.execute(
            "INSERT INTO roar.execution_step (execution, task, step, action, expected, observed, deviated, "
            "table_name, observations) VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s) "
            # the log is the clients' to write, so another client may have taken this step's key first: the
            # observations still count, and the executor goes on (it only appends, it never reads its own log)
            "ON CONFLICT (execution, step) DO NOTHING",
            (execution, record.task, record.step, record.action, record.expected, record.observed, record.deviated,
             None if record.table is None else f"roar.{record.table}", len(record.rows)),
        )  # fmt: skip
    conn.commit()  # the log row is the step's account: it must not wait for whatever the caller does next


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
