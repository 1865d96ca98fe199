"""The learning loop against a real PostgreSQL and a real `roar worker` subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import psycopg
import pytest

from roar.db import embedded, migrate
from roar.db.connect import connect, with_user
from roar.settings import Settings
from roar.worker.candidates import relation

STACK = [
    # below, above, effect: a tiny stacking world with structure to learn
    (
        below,
        above,
        "inserted-in"
        if below.startswith("cup") and above.startswith("ball")
        else "tumbled-over"
        if below.startswith("ball")
        else "piled-up",
    )
    for below in ("cup-a", "cup-b", "cup-c", "box-a", "box-b", "ball-a", "ball-b")
    for above in ("ball-a", "ball-b", "box-a", "box-b", "cup-a")
    if below != above
]


def wait_until(predicate: Callable[[], object], timeout: float = 120.0, every: float = 0.1):
    """Poll ``predicate`` until it is true; its value. The default deadline is for a loaded 2-core machine (a
    worker subprocess's start alone took over 30 s at load 13); a passing wait costs none of it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout} s")


def worker_env(settings: Settings, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env.update(
        ROAR_DATABASE_URL=settings.database_url or "",
        ROAR_WORKER_POLL_INTERVAL="0.5",
        ROAR_WORKER_CLAIM_TIMEOUT="3",
        ROAR_WORKER_HEARTBEAT="0.5",
        **extra,
    )
    return env


@contextmanager
def running_worker(settings: Settings, **extra: str) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "roar.cli", "worker"],
        env=worker_env(settings, **extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def run_once(settings: Settings, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "roar.cli", "worker", "--once"],
        env=worker_env(settings, **extra),
        capture_output=True,
        text=True,
        timeout=120,
    )


def seed_stack(conn: psycopg.Connection, rows=STACK) -> None:
    with conn.cursor() as cur:
        cur.executemany(
            "INSERT INTO roar.interaction (action, object, other_object, effect, source) "
            "VALUES ('stack', %s, %s, %s, 'sim')",
            rows,
        )
    conn.commit()


def cell(conn, below: str, above: str):
    return conn.execute(
        "SELECT effect, source, confidence FROM roar.interaction WHERE action = 'stack' AND object = %s "
        "AND other_object = %s ORDER BY source = 'predicted'",
        (below, above),
    ).fetchall()


def test_a_null_inserted_with_psycopg_is_filled(db):
    with connect(db, "client") as conn, running_worker(db) as worker:
        seed_stack(conn)
        conn.execute(
            "INSERT INTO roar.interaction (action, object, other_object, effect) "
            "VALUES ('stack', 'ball-a', 'cup-b', NULL)"
        )
        conn.commit()

        def fetch():
            rows = conn.execute(
                "SELECT effect, source, model_run FROM roar.interaction WHERE object = 'ball-a' "
                "AND other_object = 'cup-b'"
            ).fetchall()
            conn.rollback()
            return rows if rows and rows[0][0] is not None else None

        filled = wait_until(fetch)
        assert filled == [("tumbled-over", "predicted", filled[0][2])] and filled[0][2] is not None
        # the absent cells of the cross product are predicted too, each with its confidence
        count = conn.execute(
            "SELECT count(*) FROM roar.interaction WHERE source = 'predicted' AND confidence IS NOT NULL"
        ).fetchone()[0]
        assert count >= 7 * 6 - len(STACK)
        run = conn.execute(
            "SELECT learner, status, rows_trained, metrics ? 'timings' FROM roar.model_run ORDER BY id DESC LIMIT 1"
        ).fetchone()
        assert run[1:] == ("finished", len(STACK), True)
        assert run[0] in {e.candidate.name for e in relation()} | {"stacked", "constant"}  # chosen by cross-validation
        assert worker.poll() is None


def test_the_seed_wide_table_example_is_filled(db):
    with connect(db, "client", autocommit=True) as conn:
        conn.execute(
            "CREATE TABLE object_object_feature (object text PRIMARY KEY, cutable boolean, rollable boolean, "
            "main_color text, edible boolean)"
        )
        conn.execute(
            "INSERT INTO object_object_feature VALUES ('ball', false, true, 'red', false), "
            "('cucumber', true, true, 'green', true), ('box', false, false, 'brown', false), "
            "('apple', true, true, 'red', true), ('knife', false, false, 'grey', false), "
            "('banana', true, false, 'yellow', true)"
        )
        assert conn.execute("SELECT roar.watch('public.object_object_feature')").fetchone() == (
            "public.object_object_feature",
        )
        # the seed's INSERT, as written (typos fixed)
        conn.execute(
            "INSERT INTO object_object_feature (object, cutable, rollable, main_color, edible) "
            "VALUES ('carrot', true, NULL, 'orange', true)"
        )
        assert run_once(db).returncode == 0
        rollable = conn.execute("SELECT rollable FROM object_object_feature WHERE object = 'carrot'").fetchone()[0]
        assert rollable in (True, False)
        provenance = conn.execute(
            "SELECT column_name, value, confidence > 0, model_run IS NOT NULL FROM roar.predicted_cell "
            'WHERE row_key = \'{"object": "carrot"}\''
        ).fetchall()
        assert provenance == [("rollable", rollable, True, True)]
        # a client's write to the predicted cell makes it an observation: the next refit keeps it
        conn.execute("UPDATE object_object_feature SET rollable = %s WHERE object = 'carrot'", (not rollable,))
        assert run_once(db).returncode == 0
        assert conn.execute("SELECT rollable FROM object_object_feature WHERE object = 'carrot'").fetchone() == (
            not rollable,
        )
        assert conn.execute("SELECT count(*) FROM roar.predicted_cell").fetchone() == (0,)
        conn.execute("SELECT roar.unwatch('public.object_object_feature')")
        assert conn.execute("SELECT count(*) FROM roar.watched_table").fetchone() == (0,)
        triggers = conn.execute(
            "SELECT count(*) FROM pg_trigger WHERE tgrelid = 'object_object_feature'::regclass AND NOT tgisinternal"
        ).fetchone()
        assert triggers == (0,)


def test_an_observation_committed_mid_refit_is_never_overwritten(db):
    with connect(db, "client") as conn:
        seed_stack(conn)
        for attempt in range(4):
            below, above = ("ball-a", "cup-b") if attempt % 2 == 0 else ("box-a", "cup-c")
            conn.execute("DELETE FROM roar.interaction WHERE object = %s AND other_object = %s", (below, above))
            conn.execute(
                "INSERT INTO roar.interaction (action, object, other_object, effect) VALUES ('stack', %s, %s, NULL)",
                (below, above),
            )
            conn.commit()
            worker = subprocess.Popen(
                [sys.executable, "-m", "roar.cli", "worker", "--once"],
                env=worker_env(db, ROAR_WORKER_FIT_DELAY="3"),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            log = Log(worker.stderr)
            # until the worker has read its snapshot (it then fits, and waits the fit delay before writing), then
            # observe the cell; the deadline is for a loaded 2-core machine, where the worker's start alone took
            # over 30 s (the citus tier, load 13); a worker that exits first ends the wait with its log
            log.wait_for('"snapshot read"', timeout=300)
            conn.execute(
                "UPDATE roar.interaction SET effect = 'covered', confidence = 1 "
                "WHERE object = %s AND other_object = %s",
                (below, above),
            )
            observed_at = conn.execute("SELECT clock_timestamp()").fetchone()[0]
            conn.commit()
            assert worker.wait(timeout=300) == 0, log.text()
            rows = cell(conn, below, above)
            assert rows[0][:2] == ("covered", "observed"), rows
            assert all(source != "predicted" for _, source, _ in rows)
            # the observation arrived after the first run's snapshot, so a later run trained on it
            covering_run_started = conn.execute(
                "SELECT r.started_at FROM roar.change c JOIN roar.model_run r ON r.id = c.processed_run "
                "WHERE c.op = 'UPDATE' ORDER BY c.id DESC LIMIT 1"
            ).fetchone()[0]
            conn.rollback()
            assert covering_run_started > observed_at


def test_kill_9_mid_refit_then_restart_loses_nothing(db):
    with connect(db, "client") as conn:
        seed_stack(conn)
        worker = subprocess.Popen(
            [sys.executable, "-m", "roar.cli", "worker"],
            env=worker_env(db, ROAR_WORKER_FIT_DELAY="30"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_until(
            lambda: conn.execute("SELECT 1 FROM roar.model_run WHERE status = 'running'").fetchone() or conn.rollback(),
            every=0.05,
        )
        worker.kill()  # SIGKILL mid-refit
        worker.wait()
        assert conn.execute("SELECT count(*) FROM roar.interaction WHERE source = 'predicted'").fetchone() == (0,)
        pending = conn.execute("SELECT count(*) FROM roar.change WHERE processed_run IS NULL").fetchone()[0]
        conn.rollback()
        assert pending == len(STACK)  # nothing was marked: no partial write
        result = run_once(db)
        assert result.returncode == 0, result.stderr
        assert conn.execute("SELECT count(*) FROM roar.change WHERE processed_run IS NULL").fetchone() == (0,)
        predicted = conn.execute("SELECT count(*) FROM roar.interaction WHERE source = 'predicted'").fetchone()[0]
        assert predicted == 7 * 6 - len(STACK)  # every untried ordered pair of the 7 objects


def test_sigterm_stops_the_worker_cleanly(db):
    with running_worker(db) as worker:
        # Signal only once it is up: before its handlers exist, SIGTERM kills Python like any process.
        for line in iter(worker.stderr.readline, ""):
            if '"listening"' in line:
                break
        worker.send_signal(signal.SIGTERM)
        assert worker.wait(timeout=20) == 0
        assert '"worker stopped"' in worker.stderr.read()


def test_a_forged_notify_costs_only_one_wasted_check(db):
    with connect(db, "client", autocommit=True) as conn, running_worker(db) as worker:
        seed_stack(conn)
        wait_until(lambda: conn.execute("SELECT count(*) FROM roar.model_run WHERE status = 'finished'").fetchone()[0])
        runs = conn.execute("SELECT count(*) FROM roar.model_run").fetchone()[0]
        for _ in range(5):
            conn.execute("NOTIFY roar_change, 'roar.interaction'")
            conn.execute("SELECT pg_notify('roar_change', 'no.such_table')")
        # the positive signal: a real change sent after the forged ones. Its notification reaches the worker
        # after theirs (one session, in order), so once its run has finished the forged ones were handled too,
        # and the only run they may have caused is this one
        conn.execute("INSERT INTO roar.interaction (action, object, other_object, effect) "
                     "VALUES ('stack', 'ball-c', 'box-a', 'tumbled-over')")  # fmt: skip
        wait_until(lambda: conn.execute("SELECT 1 FROM roar.change WHERE processed_run IS NULL").fetchone() is None
                   and conn.execute("SELECT count(*) FROM roar.model_run WHERE status = 'finished'").fetchone()[0]
                   > runs)  # fmt: skip
        assert conn.execute("SELECT count(*) FROM roar.model_run").fetchone()[0] == runs + 1
        assert worker.poll() is None


def test_a_client_cannot_forge_predictions_even_through_the_worker_tables(db):
    with connect(db, "client", autocommit=True) as conn:
        for statement in (
            "UPDATE roar.refit_job SET worker = 'me'",
            "UPDATE roar.change SET processed_run = NULL",
            "INSERT INTO roar.suggestion_entry (table_name, model_run, rank, cell, confidence) "
            "VALUES ('x', 1, 1, '{}', 0)",
        ):
            with pytest.raises(psycopg.errors.InsufficientPrivilege):
                conn.execute(statement)


@pytest.mark.slow  # own server or processes
def test_postgres_restarted_under_the_worker(tmp_path):
    settings = Settings(data_dir=tmp_path / "pg", database_url=None, database_name="roar")
    url = embedded.start(settings)
    migrate.upgrade(url)
    external = Settings(database_url=url, data_dir=tmp_path / "pg")
    try:
        with running_worker(external) as worker:
            log = Log(worker.stderr)
            with psycopg.connect(with_user(url, "roar_client")) as conn:
                seed_stack(conn)
                wait_until(
                    lambda: (
                        conn.execute("SELECT count(*) FROM roar.model_run WHERE status = 'finished'").fetchone()[0]
                        or conn.rollback()
                    ),
                    timeout=60,
                )
            embedded.stop(settings)
            log.wait_for("database unreachable, reconnecting", timeout=60)  # the worker saw it go
            embedded.start(settings)
            with psycopg.connect(with_user(url, "roar_client")) as conn:
                conn.execute(
                    "INSERT INTO roar.interaction (action, object, other_object, effect) VALUES "
                    "('stack', 'ball-c', 'box-a', 'tumbled-over'), ('stack', 'ball-c', 'box-b', NULL)"
                )
                conn.commit()

                def filled():
                    row = conn.execute(
                        "SELECT effect, source FROM roar.interaction WHERE object = 'ball-c' AND other_object = 'box-b'"
                    ).fetchall()
                    conn.rollback()
                    return row if row and row[0][0] else None

                assert wait_until(filled, timeout=60) == [("tumbled-over", "predicted")]
            assert worker.poll() is None
        assert '"worker stopped"' in log.text(), log.text()  # and it stopped cleanly once told to
    finally:
        embedded.stop(settings)


def test_suggestions_and_freshness_are_visible_in_sql_and_the_cli(db, env_for):
    from typer.testing import CliRunner

    from roar.cli import app

    env_for(db)
    runner = CliRunner()
    with connect(db, "client", autocommit=True) as conn:
        seed_stack(conn)
        assert conn.execute(
            "SELECT pending_changes > 0 FROM roar.freshness WHERE table_name = 'roar.interaction'"
        ).fetchone() == (True,)
        stale = " ".join(runner.invoke(app, ["status"]).output.split())
        assert run_once(db).returncode == 0
        fresh = conn.execute(
            "SELECT pending_changes, last_run IS NOT NULL FROM roar.freshness WHERE table_name = 'roar.interaction'"
        ).fetchone()
        assert fresh == (0, True)
        tried = {(below, above) for below, above, _ in STACK}
        suggested = conn.execute(
            "SELECT cell->>'object', cell->>'other_object' FROM roar.suggestion "
            "WHERE table_name = 'roar.interaction' ORDER BY rank"
        ).fetchall()
    assert suggested and not tried & set(suggested)  # only untried cells are suggested
    assert "never" in stale
    listed = runner.invoke(app, ["suggest", "--table", "interaction", "-n", "3"])
    assert listed.exit_code == 0, listed.output
    assert "least certain untried cells of roar.interaction" in " ".join(listed.output.split())
    assert sum(1 for line in listed.output.splitlines() if "action=stack" in line) == 3
    unknown = runner.invoke(app, ["suggest", "--table", "nope"])
    assert unknown.exit_code == 2 and "does not learn nope" in unknown.output


def roar_entry(*args: str) -> list[str]:
    """`roar ARGS` as the console script runs it (the entry point installs the signal handlers first)."""
    return [sys.executable, "-m", "roar", *args]


# Every way to start `roar`: the console script as installed, and the two -m forms.
ENTRIES = {
    "script": [str(Path(sys.executable).with_name("roar"))],
    "m-roar": [sys.executable, "-m", "roar"],
    "m-roar.cli": [sys.executable, "-m", "roar.cli"],
}
# Moments of a restart after kill -9, with pending cells: a milestone the test waits for, then a small offset.
# Start-up is where the entry points differ, so each of them meets the early moments; the later ones rotate.
EARLY = [("handler", 0.0), ("importing", 0.0), ("importing", 0.05)]  # handler installed; a library is loading
LATER = [
    ("connected", 0.0), ("connected", 0.01),  # its first connection: checking the schema's revision
    ("started", 0.0), ("started", 0.02),
    ("listening", 0.0), ("listening", 0.02),
    ("claimed", 0.0), ("claimed", 0.01),  # it took over the dead worker's claim and marked its run abandoned
    ("fitting", 0.0), ("fitting", 0.02), ("fitting", 0.1),  # its own run is running: the learner is fitting
    ("written", 0.0), ("written", 0.02),  # its refit finished: predictions written, waiting for more
    ("exiting", 0.0), ("exiting", 0.1), ("exiting", 0.5),  # `worker --once` done: the interpreter is tearing down
]  # fmt: skip
MOMENTS = [(entry, *moment) for entry in ENTRIES for moment in EARLY] + [
    (list(ENTRIES)[i % len(ENTRIES)], *moment) for i, moment in enumerate(LATER)
]
LOGGED = {"started": '"worker started"', "listening": '"listening"', "written": '"refit finished"',
          "claimed": '"runs left running marked abandoned"', "exiting": '"worker stopped"'}  # fmt: skip
OBJECTS = ("cup-a", "cup-b", "cup-c", "box-a", "box-b", "ball-a", "ball-b")
REFILLED = [(below, above) for above in ("cup-b", "cup-c") for below in OBJECTS if below != above][:10]  # untried


class Log:
    """A process's stderr lines as they come, read by a thread: wait for one, or take them all at the end."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self.closed = False
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._reader.start()

    def _read(self, stream) -> None:
        for line in iter(stream.readline, ""):
            with self._changed:
                self.lines.append(line)
                self._changed.notify_all()
        with self._changed:
            self.closed = True
            self._changed.notify_all()

    def wait_for(self, text: str, timeout: float = 120) -> None:
        with self._changed:
            found = self._changed.wait_for(lambda: self.closed or any(text in line for line in self.lines), timeout)
            assert found and any(text in line for line in self.lines), f"no {text} line in {''.join(self.lines)}"

    def text(self) -> str:
        self._reader.join(timeout=30)
        return "".join(self.lines)


def sigterm_caught(pid: int) -> bool:
    """Whether process ``pid`` has a handler for SIGTERM: bit 15 of SigCgt in /proc/PID/status (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    return False


def loads_a_library(pid: int) -> bool:
    """Whether a compiled extension of an installed library is mapped into process ``pid`` (/proc/PID/maps)."""
    return any("site-packages" in line and ".so" in line for line in Path(f"/proc/{pid}/maps").read_text().splitlines())


def reach(milestone: str, worker: subprocess.Popen, log: Log, admin: psycopg.Connection, since) -> None:
    """Wait (on /proc, the log or the database, never on time) until the restarted worker is at ``milestone``."""
    mine = f"%:{worker.pid}"
    if milestone == "handler":
        wait_until(lambda: worker.poll() is not None or sigterm_caught(worker.pid), every=0.001)
    elif milestone == "importing":
        wait_until(lambda: worker.poll() is not None or loads_a_library(worker.pid), every=0.001)
    elif milestone == "connected":
        connected = ("SELECT 1 FROM pg_stat_activity WHERE datname = current_database() AND pid <> pg_backend_pid() "
                     "AND backend_type = 'client backend' AND backend_start > %s")  # fmt: skip
        wait_until(lambda: admin.execute(connected, (since,)).fetchone(), every=0.005)
    elif milestone == "fitting":
        # its run has started (running while the learner fits; finished already, should the poll come late)
        wait_until(lambda: admin.execute("SELECT 1 FROM roar.model_run WHERE worker LIKE %s", (mine,)).fetchone(),
                   every=0.005)  # fmt: skip
    else:
        log.wait_for(LOGGED[milestone])


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads signal masks from /proc (Linux)")
@pytest.mark.parametrize(("entry", "milestone", "offset"), MOMENTS, ids=[f"{e}-{m}+{o}" for e, m, o in MOMENTS])
def test_sigterm_to_the_group_at_any_moment_of_a_restart_and_refill_stops_cleanly(db, entry, milestone, offset):
    """kill -9 mid-fit, 10 cells left to fill, a restart: a SIGTERM to its group at any moment ends it with 0.

    Supervisors signal the whole group, often while the service is still starting. What comes before the
    handler is only the interpreter's own start (tests/test_shutdown.py); from there on every moment is covered.
    """
    if not Path(ENTRIES[entry][0]).exists():
        pytest.skip("the console script is installed with the package (pip install -e .)")
    with connect(db, "client") as conn, psycopg.connect(db.database_url, autocommit=True) as admin:
        seed_stack(conn)
        dead = subprocess.Popen(roar_entry("worker"), env=worker_env(db, ROAR_WORKER_FIT_DELAY="60"),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        wait_until(lambda: admin.execute("SELECT 1 FROM roar.model_run WHERE status = 'running'").fetchone(),
                   timeout=120, every=0.05)  # fmt: skip
        dead.kill()  # mid-fit
        dead.wait()
        with conn.cursor() as cur:
            cur.executemany("INSERT INTO roar.interaction (action, object, other_object, effect) "
                            "VALUES ('stack', %s, %s, NULL)", REFILLED)  # fmt: skip
        conn.commit()
        since = admin.execute("SELECT clock_timestamp()").fetchone()[0]
        once = ["--once"] if milestone == "exiting" else []  # it exits by itself, as a restart by a script does
        worker = subprocess.Popen([*ENTRIES[entry], "worker", *once], env=worker_env(db), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
        log = Log(worker.stderr)
        try:
            reach(milestone, worker, log, admin, since)
            if offset:
                time.sleep(offset)  # a fixed step past the milestone, to spread the moments
            os.killpg(worker.pid, signal.SIGTERM)
            code = worker.wait(timeout=60)
        finally:
            if worker.poll() is None:
                worker.kill()
        text = log.text()
        assert code == 0 and "Traceback" not in text and text.count('"worker stopped"') == 1, (code, text)
        runs = dict(admin.execute("SELECT status, count(*) FROM roar.model_run WHERE worker LIKE %s GROUP BY status",
                                  (f"%:{worker.pid}",)).fetchall())  # fmt: skip
        assert "running" not in runs, runs  # a refit it was fitting is marked abandoned, not left running
        filled = admin.execute(
            "SELECT count(*) FROM roar.interaction i JOIN unnest(%s::text[], %s::text[]) AS c(below, above) "
            "ON i.object = c.below AND i.other_object = c.above WHERE i.effect IS NOT NULL",
            ([b for b, _ in REFILLED], [a for _, a in REFILLED])).fetchone()[0]  # fmt: skip
        assert filled == (len(REFILLED) if runs.get("finished") else 0), (filled, runs)  # all or nothing


@pytest.mark.slow  # own server or processes
def test_a_second_signal_forces_the_exit():
    script = ("import os, signal, time; from roar import shutdown; shutdown.install(); "
              "os.kill(os.getpid(), signal.SIGTERM); assert shutdown.requested.is_set(); "
              "os.kill(os.getpid(), signal.SIGTERM); time.sleep(30)")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert done.returncode == 128 + signal.SIGTERM
    assert "second SIGTERM: exiting now" in done.stderr


def test_a_run_killed_with_kill_9_is_marked_abandoned_when_its_table_is_claimed_again(db):
    with connect(db, "client") as conn:
        seed_stack(conn)
        worker = subprocess.Popen(roar_entry("worker"), env=worker_env(db, ROAR_WORKER_FIT_DELAY="30"),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        (killed,) = wait_until(
            lambda: conn.execute("SELECT id FROM roar.model_run WHERE status = 'running'").fetchone() or conn.rollback()
        )
        worker.kill()
        worker.wait()
        assert run_once(db).returncode == 0
        status, reason = conn.execute("SELECT status, metrics->>'reason' FROM roar.model_run WHERE id = %s",
                                      (killed,)).fetchone()  # fmt: skip
        assert status == "abandoned" and "its worker died" in reason
        assert conn.execute("SELECT count(*) FROM roar.model_run WHERE status = 'running'").fetchone() == (0,)


@pytest.mark.slow  # own server or processes
def test_roar_db_stop_holds_while_a_worker_runs(server_dir):
    """The worker must not restart the embedded server the user stopped; it waits, says why, and comes back."""
    data = server_dir  # short: the server's Unix socket path is limited
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env.update(ROAR_DATA_DIR=str(data), ROAR_WORKER_POLL_INTERVAL="0.5")
    own = Settings(data_dir=data, database_url=None)
    assert subprocess.run(roar_entry("migrate"), env=env, capture_output=True, timeout=120).returncode == 0
    worker = subprocess.Popen(roar_entry("worker"), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)  # fmt: skip
    try:
        for line in iter(worker.stderr.readline, ""):
            if '"listening"' in line:
                break
        stop = subprocess.run(roar_entry("db", "stop"), env=env, capture_output=True, text=True, timeout=60)
        assert stop.returncode == 0 and stop.stdout.strip() == "stopped"
        # the stop says what it cut off: the worker's connections
        assert "connection(s) were open (roar_" in stop.stderr and "`roar worker` loses the database" in stop.stderr
        seen = []
        for line in iter(worker.stderr.readline, ""):  # the positive signal first: the worker saw the stop
            seen.append(line)
            if "is not running (stopped with `roar db stop`?)" in line:
                break
        for line in iter(worker.stderr.readline, ""):  # and tried again, at least once, after saying so
            seen.append(line)
            if "is not running" in line:
                break
        assert not embedded.status(own).running and worker.poll() is None, seen  # it waits, and started nothing
        assert subprocess.run(roar_entry("db", "start"), env=env, capture_output=True, timeout=60).returncode == 0
        for line in iter(worker.stderr.readline, ""):
            seen.append(line)
            if '"listening"' in line:
                break
        assert any("is not running (stopped with `roar db stop`?)" in line for line in seen), seen
    finally:
        worker.send_signal(signal.SIGTERM)
        assert worker.wait(timeout=30) == 0
        embedded.stop(own)


WIDE_ROWS = ("('ball', false, true), ('box', false, false), ('apple', true, true), ('knife', false, false), "
             "('cucumber', true, true), ('carrot', true, NULL)")  # fmt: skip


def test_a_table_the_learner_cannot_read_fails_once_and_does_not_spin(db):
    with connect(db, "client", autocommit=True) as conn:
        conn.execute("CREATE TABLE wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
        conn.execute("SELECT roar.watch('wide')")
        conn.execute("REVOKE SELECT ON wide FROM roar_filler")  # the owner takes the learner's rights away
        conn.execute(f"INSERT INTO wide VALUES {WIDE_ROWS}")
        assert run_once(db).returncode == 0
        runs = conn.execute("SELECT status, metrics->>'error' FROM roar.model_run WHERE table_name = 'public.wide'")
        [(status, error)] = runs.fetchall()
        assert status == "failed" and "permission denied" in error
        pending = "SELECT count(*) FROM roar.change WHERE table_name = 'public.wide' AND processed_run IS NULL"
        assert conn.execute(pending).fetchone() == (0,)


def test_a_watched_table_in_another_schema_is_reachable_or_refused_clearly(db):
    with connect(db, "owner", autocommit=True) as owner, connect(db, "client", autocommit=True) as conn:
        owner.execute("CREATE SCHEMA lab; GRANT USAGE, CREATE ON SCHEMA lab TO roar_client")
        conn.execute("CREATE TABLE lab.wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
        with pytest.raises(psycopg.errors.InsufficientPrivilege, match="the learner cannot reach schema lab") as info:
            conn.execute("SELECT roar.watch('lab.wide')")
        assert "GRANT USAGE ON SCHEMA lab TO roar_filler" in info.value.diag.message_hint
        owner.execute("GRANT USAGE ON SCHEMA lab TO roar_filler")
        conn.execute("SELECT roar.watch('lab.wide')")
        conn.execute(f"INSERT INTO lab.wide VALUES {WIDE_ROWS}")
        assert run_once(db).returncode == 0
        assert conn.execute("SELECT rollable IS NOT NULL FROM lab.wide WHERE object = 'carrot'").fetchone() == (True,)


def test_a_locked_table_is_left_for_later_not_waited_on(db):
    """A client holding a lock on its watched table: the refit gives up after lock_timeout, the changes stay."""
    with connect(db, "client", autocommit=True) as conn, connect(db, "client") as holder:
        conn.execute("CREATE TABLE wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
        conn.execute(f"INSERT INTO wide VALUES {WIDE_ROWS}")
        conn.execute("SELECT roar.watch('wide')")
        holder.execute("LOCK TABLE wide IN ACCESS EXCLUSIVE MODE")
        started = time.monotonic()
        assert run_once(db).returncode == 0
        assert time.monotonic() - started < 60
        [(status, reason)] = conn.execute(
            "SELECT status, metrics->>'reason' FROM roar.model_run WHERE table_name = 'public.wide'"
        ).fetchall()
        assert status == "abandoned" and reason.startswith("table locked")
        pending = "SELECT count(*) FROM roar.change WHERE table_name = 'public.wide' AND processed_run IS NULL"
        assert conn.execute(pending).fetchone()[0] > 0
        holder.rollback()
        assert run_once(db).returncode == 0
        assert conn.execute(pending).fetchone() == (0,)
