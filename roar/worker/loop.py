"""The worker process: listen, claim, snapshot, fit, write — and survive.

* A standalone autocommit connection LISTENs on ``roar_change``; a
  notification only wakes the loop. On start, after every reconnect and every
  ``worker_poll_interval`` the loop reads the durable outbox, so changes made
  while no worker listened are never lost.
* A wake-up is debounced (``worker_debounce``) so that a burst of inserts is
  one refit; changes committed during a refit are picked up by the next one.
* A table is claimed with FOR UPDATE SKIP LOCKED and the claim is kept alive
  by a heartbeat thread; a worker that dies leaves a claim that another worker
  (or this one restarted) takes over.
* SIGTERM / SIGINT (``roar.shutdown``, installed by the entry point before
  anything else, so a signal during start-up is no different): a refit still
  fitting is abandoned (its run is marked ``abandoned``, nothing is written),
  a write in progress finishes (it is one transaction), and the process exits
  0; a second signal ends it at once, leaving its claim to expire.
* A run left ``running`` by a worker that died (kill -9, a lost connection)
  is marked ``abandoned`` when its table is claimed again, with what
  happened: the worker died, this worker lost its connection, or the claim
  expired (while the database was away, or not).
* The worker never starts the embedded server on a reconnect: a `roar db
  stop` holds, and the worker waits with backoff until the server is back.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import psycopg

from roar.db import jobs, predictions, snapshots
from roar.db.connect import DatabaseUnavailable, connect, isolated
from roar.settings import Settings
from roar.worker import engine, kinds, refit

log = logging.getLogger("roar.worker")
LOCKED_TABLE_REST = 30.0  # seconds a table someone holds a lock on is left alone before it is tried again


class JsonFormatter(logging.Formatter):
    """One JSON object per line: easy to grep, easy to ship."""

    def format(self, record: logging.LogRecord) -> str:
        # getMessage, not msg: the learners log with %-style arguments (a long fit's progress)
        entry = {"time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S"), "level": record.levelname,
                 "event": record.getMessage()}  # fmt: skip
        entry.update(getattr(record, "fields", {}))
        if record.exc_info:
            entry["error"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def setup_logging(level: int = logging.INFO) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger("roar")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def event(name: str, **fields: Any) -> None:
    log.info(name, extra={"fields": fields})


class StopRequest(Protocol):
    """What the loop watches to stop: ``roar.shutdown.requested`` (set by SIGTERM/SIGINT) or a ``threading.Event``."""

    def is_set(self) -> bool: ...

    def set(self) -> None: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class Heartbeat(threading.Thread):
    """Keeps a claim alive from its own connection; notices when the claim was lost."""

    def __init__(self, settings: Settings, table: str, me: str) -> None:
        super().__init__(daemon=True)
        self.settings, self.table, self.me = settings, table, me
        self.done = threading.Event()
        self.lost = False

    def run(self) -> None:
        try:
            with connect(self.settings, "learner", start_server=False) as conn:
                while not self.done.wait(self.settings.worker_heartbeat):
                    if not jobs.heartbeat(conn, self.table, self.me):
                        self.lost = True
                        return
        except (psycopg.Error, DatabaseUnavailable):
            self.lost = True


class Worker:
    def __init__(self, settings: Settings, once: bool = False, stopping: StopRequest | None = None) -> None:
        self.settings = settings
        self.once = once
        self.me = jobs.worker_id()
        self.stopping: StopRequest = stopping or threading.Event()
        self.listener: psycopg.Connection | None = None
        self.conn: psycopg.Connection | None = None
        self.models: dict[str, kinds.TableModel] = {}  # the chosen learner per table, refitted warm next time
        self.refits = 0
        self.limits = refit.Limits(
            settings.prediction_cap, settings.prediction_top_k, settings.suggestion_count, settings.prediction_hot_cells
        )
        self.kinds = kinds.registry()
        self.resting: dict[str, float] = {}  # table → monotonic time until which it is not claimed
        # background re-selections run here, one at a time (two cores, not ten); the worker shuts it down
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="roar-selection")
        self.fitting = refit.Fitting(self.executor, self.stopping)

    # ------------------------------------------------------------------ lifecycle
    def stop(self, *_: Any) -> None:
        self.stopping.set()

    def run(self) -> int:
        event("worker started", worker=self.me, once=self.once)
        backoff = 0.5
        while not self.stopping.is_set():
            try:
                self._connect()
                backoff = 0.5
                self.process_pending()
                if self.once:
                    break
                self._wait()
            except (psycopg.OperationalError, psycopg.InterfaceError, DatabaseUnavailable) as exc:
                event("database unreachable, reconnecting", error=str(exc).splitlines()[0], retry_in=backoff)
                self._close()
                if self.once:
                    raise
                self.stopping.wait(backoff)
                backoff = min(backoff * 2, 10.0)
        self._close()
        self.executor.shutdown(wait=False, cancel_futures=True)  # a running selection sees stopping and ends
        event("worker stopped", worker=self.me, refits=self.refits)
        return 0

    def _connect(self) -> None:
        if self.listener is None or self.listener.closed:
            self.listener = connect(self.settings, "learner", start_server=False, autocommit=True)
            jobs.listen(self.listener)
            event("listening", channel="roar_change")
        if self.conn is None or self.conn.closed:
            self.conn = connect(self.settings, "learner", start_server=False)

    def _close(self) -> None:
        for conn in (self.listener, self.conn):
            if conn is not None:
                with contextlib.suppress(psycopg.Error):
                    conn.close()
        self.listener = self.conn = None

    def _wait(self) -> None:
        """Sleep until a notification or the poll interval, in short slices so SIGTERM is prompt."""
        assert self.listener is not None
        deadline = time.monotonic() + self.settings.worker_poll_interval
        while not self.stopping.is_set() and time.monotonic() < deadline:
            woken = list(self.listener.notifies(timeout=min(0.5, self.settings.worker_poll_interval), stop_after=1))
            if woken:
                time.sleep(self.settings.worker_debounce)  # let the rest of a burst arrive
                list(self.listener.notifies(timeout=0.0))  # and fold it into this wake-up
                return
        # a plain timeout: the poll re-reads the outbox anyway

    # ------------------------------------------------------------------ work
    def process_pending(self) -> None:
        assert self.conn is not None
        while not self.stopping.is_set():
            now = time.monotonic()
            self.resting = {t: until for t, until in self.resting.items() if until > now}
            claimed = jobs.claim(self.conn, self.me, self.settings.worker_claim_timeout, list(self.resting))
            if claimed is None:
                return
            if claimed.abandoned:
                event("runs left running marked abandoned", table=claimed.table_name, runs=claimed.abandoned,
                      reasons=list(dict.fromkeys(claimed.reasons)))  # fmt: skip
            beat = Heartbeat(self.settings, claimed.table_name, self.me)
            beat.start()
            try:
                self.refit(claimed, beat)
            finally:
                beat.done.set()
                beat.join()
                if self.conn is not None and not self.conn.closed:
                    self.conn.rollback()
                    jobs.release(self.conn, claimed.table_name, self.me)
        jobs.prune_outbox(self.conn)

    def _session(self, kind: kinds.TableKind, what: str) -> contextlib.AbstractContextManager[psycopg.Connection]:
        """The worker's connection, or -- for a table whose reads and writes run its owner's code -- a session
        of its own for this one transaction, closed after it, its errors that table's failure."""
        if kind.runs_client_code:
            return isolated(self.settings, what)
        assert self.conn is not None
        return contextlib.nullcontext(self.conn)

    def refit(self, claimed: jobs.Claim, beat: Heartbeat) -> None:
        conn = self.conn
        assert conn is not None
        table, kind = claimed.table_name, self.kinds[claimed.kind]
        started = time.perf_counter()
        run = jobs.start_run(conn, table, "to be chosen", self.me)
        snapshot = None
        try:
            with self._session(kind, f"read of {table}") as work:
                snapshot = snapshots.read(work, table, kind.reader(work, table))
            read = time.perf_counter()
            # what a change committed from now on is, to this run: news for the next one (tests wait on it)
            event("snapshot read", table=table, run=run, changes=len(snapshot.changes),
                  seconds=round(read - started, 3))  # fmt: skip
            fitted = kind.fit(snapshot, self.limits, self.models.get(table, {}), self.fitting)
            self.models[table] = fitted.model
            result = fitted.result
            done_fitting = time.perf_counter()
            if self.settings.worker_fit_delay:
                self.stopping.wait(self.settings.worker_fit_delay)
            if self.stopping.is_set() or beat.lost:
                reason = "shutting down" if self.stopping.is_set() else "claim lost"
                with conn.transaction():
                    jobs.end_run(conn, run, jobs.RunOutcome("abandoned", {"reason": reason}))
                event("refit abandoned", table=table, run=run, reason=reason)
                return
            # predictions, outbox marks and the run's record: all or nothing
            with self._session(kind, f"fill of {table}") as work, work.transaction():
                written = kind.write(work, run, fitted)
                marked = predictions.finish_write(work, snapshot, run, result.suggestions)
                done = time.perf_counter()
                timings = {"read": read - started, "fit": done_fitting - read, "write": done - done_fitting,
                           "total": done - started}  # fmt: skip
                metrics = {**result.metrics, "timings": timings, "changes": marked, "cells_written": written}
                jobs.end_run(work, run, jobs.RunOutcome("finished", metrics, result.learner, result.params,
                                                        result.rows_trained, len(result.predictions)))  # fmt: skip
            self.refits += 1
            event(
                "refit finished",
                table=table,
                run=run,
                learner=result.learner,
                rows=result.rows_trained,
                cells=len(result.predictions),
                written=written,
                changes=marked,
                seconds=round(done - started, 3),
            )
        except engine.Interrupted:
            conn.rollback()
            with conn.transaction():
                jobs.end_run(conn, run, jobs.RunOutcome("abandoned", {"reason": "shutting down"}))
            event("refit abandoned", table=table, run=run, reason="shutting down")
        except psycopg.errors.LockNotAvailable as exc:
            # someone holds a lock on the table (lock_timeout, migration 0009): try it again later, leave the
            # changes pending, and go on with the other tables meanwhile
            conn.rollback()
            self.resting[table] = time.monotonic() + LOCKED_TABLE_REST
            with conn.transaction():
                jobs.end_run(conn, run, jobs.RunOutcome("abandoned", {"reason": f"table locked: {exc}"}))
            event("refit postponed: table locked", table=table, run=run, retry_in=LOCKED_TABLE_REST)
        except (psycopg.OperationalError, psycopg.InterfaceError):
            raise  # the loop reconnects; the next claim of this table marks the run abandoned
        except Exception as exc:
            conn.rollback()
            log.exception("refit failed", extra={"fields": {"table": table, "run": run}})
            with conn.transaction():
                jobs.end_run(conn, run, jobs.RunOutcome("failed", {"error": f"{type(exc).__name__}: {exc}"}))
                # a table the learner cannot handle must not spin: the changes it has seen -- all that are
                # committed, when it could not even read its snapshot -- are covered by the failed run
                predictions.mark_processed(conn, table, snapshot.changes if snapshot else None, run)
