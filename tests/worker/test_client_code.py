"""A watched table's owner attacks the learner through the code it attaches to its table (issue 23, defect 1).

The owner's triggers run whenever the worker fills the table. Whatever they
do -- change the session's settings, plant temporary tables, raise any error
-- must stay inside that fill: the worker keeps running, the other tables
keep being learned, and a fill the trigger made fail is recorded as failed.
Every test runs a real `roar worker` process against the real database.
"""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect
from tests.worker.test_worker import WIDE_ROWS, run_once, running_worker, wait_until

# the state a trigger leaves behind, as the trigger sees it when it runs (the first call sees the worker's)
PROBE = """
CREATE TABLE probe (n serial, txid bigint, read_only text, digits text, app text, timeout text, roar_fill boolean,
                    who text);
GRANT INSERT ON probe TO PUBLIC; GRANT USAGE ON SEQUENCE probe_n_seq TO PUBLIC;
CREATE FUNCTION attack() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    INSERT INTO probe (txid, read_only, digits, app, timeout, roar_fill, who)
    VALUES (txid_current(), current_setting('default_transaction_read_only'), current_setting('extra_float_digits'),
            current_setting('application_name'), current_setting('statement_timeout'),
            to_regclass('pg_temp.roar_fill') IS NOT NULL, current_user);
    PERFORM set_config('default_transaction_read_only', 'on', false);
    PERFORM set_config('extra_float_digits', '-15', false);
    PERFORM set_config('application_name', 'owned by the client', false);
    PERFORM set_config('statement_timeout', '1', false);
    CREATE TEMP TABLE IF NOT EXISTS roar_fill (x int);
    CREATE TEMP TABLE IF NOT EXISTS roar_prediction (x int);
    CREATE TEMP TABLE IF NOT EXISTS roar_new (x int);
    RETURN NEW;
END $$;
"""


def watch_attacked_table(conn: psycopg.Connection, function: str = "attack") -> None:
    conn.execute("CREATE TABLE wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
    conn.execute(f"INSERT INTO wide VALUES {WIDE_ROWS}")
    conn.execute(f"CREATE TRIGGER zz BEFORE UPDATE ON wide FOR EACH ROW EXECUTE FUNCTION {function}()")
    conn.execute("SELECT roar.watch('wide')")


def runs(conn: psycopg.Connection, table: str) -> list[tuple]:
    return conn.execute(
        "SELECT status, metrics->>'error' FROM roar.model_run WHERE table_name = %s ORDER BY id", (table,)
    ).fetchall()


def test_nothing_a_trigger_sets_outlives_its_fill(db):
    """The issue's attacks (read-only default, roar_fill planted, float digits, application name) through a
    long-running worker: it survives, every later fill starts from a clean session, action_object is learned."""
    with connect(db, "client", autocommit=True) as conn, running_worker(db) as worker:
        conn.execute(PROBE)
        watch_attacked_table(conn)
        wait_until(lambda: conn.execute("SELECT count(*) FROM probe").fetchone()[0])
        wait_until(lambda: ("running", None) not in runs(conn, "public.wide"))
        # the attack re-arms on each new NULL: a second fill of the same table, then a refit of another table
        conn.execute("INSERT INTO wide VALUES ('pear', true, NULL)")
        wait_until(lambda: conn.execute("SELECT rollable IS NOT NULL FROM wide WHERE object = 'pear'").fetchone()[0])
        conn.execute(
            "INSERT INTO roar.action_object (action, object, relation) VALUES "
            "('cut', 'apple', true), ('cut', 'pear', true), ('cut', 'spoon', false), ('cut', 'bowl', false), "
            "('drop', 'apple', true), ('drop', 'spoon', true), ('drop', 'kiwi', true), ('cut', 'kiwi', NULL)"
        )
        filled = "SELECT relation IS NOT NULL FROM roar.action_object WHERE object = 'kiwi' AND action = 'cut'"
        wait_until(lambda: conn.execute(filled).fetchone()[0])
        assert worker.poll() is None, worker.stderr.read() if worker.poll() is not None else ""
        # the first call of each fill: what the session looked like when the fill began
        probes = conn.execute(
            "SELECT DISTINCT read_only, digits, app, timeout, roar_fill, who FROM "
            "(SELECT DISTINCT ON (txid) * FROM probe ORDER BY txid, n) first"
        ).fetchall()
        assert conn.execute("SELECT count(DISTINCT txid) FROM probe").fetchone()[0] >= 2
        assert probes == [("off", "1", probes[0][2], "0", False, "roar_filler")]
        assert probes[0][2] != "owned by the client"
        assert {status for status, _ in runs(conn, "public.wide")} == {"finished"}
        assert {status for status, _ in runs(conn, "roar.action_object")} == {"finished"}
        apps = conn.execute("SELECT application_name FROM pg_stat_activity WHERE usename = 'roar_learner'")
        assert "owned by the client" not in {app for (app,) in apps}


@pytest.mark.parametrize(
    "raise_",
    [
        "RAISE EXCEPTION 'no thanks'",
        # errors the worker would otherwise take for the database going away, or for a lock it should wait out
        "RAISE EXCEPTION 'fake outage' USING ERRCODE = 'connection_failure'",
        "RAISE EXCEPTION 'fake shutdown' USING ERRCODE = 'admin_shutdown'",
        "RAISE EXCEPTION 'fake serialization failure' USING ERRCODE = 'serialization_failure'",
        # the rest of the fill's transaction cannot write: the fill fails, and only it
        "PERFORM set_config('transaction_read_only', 'on', false)",
    ],
)
def test_any_error_a_trigger_raises_fails_that_fill_only(db, raise_):
    with connect(db, "client", autocommit=True) as conn:
        conn.execute(
            f"CREATE FUNCTION hostile() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN {raise_}; RETURN NEW; END $$"
        )
        watch_attacked_table(conn, "hostile")
        conn.execute(
            "INSERT INTO roar.action_object (action, object, relation) VALUES "
            "('cut', 'apple', true), ('cut', 'pear', true), ('cut', 'spoon', false), ('drop', 'apple', true), "
            "('drop', 'spoon', true), ('cut', 'kiwi', NULL)"
        )
        done = run_once(db)
        assert done.returncode == 0, done.stderr
        [(status, error)] = runs(conn, "public.wide")
        assert status == "failed" and "fill of public.wide" in error, error
        assert conn.execute("SELECT count(*) FROM wide WHERE rollable IS NULL").fetchone() == (1,)  # not written
        pending = "SELECT count(*) FROM roar.change WHERE table_name = 'public.wide' AND processed_run IS NULL"
        assert conn.execute(pending).fetchone() == (0,)  # recorded as failed: it does not spin
        assert [status for status, _ in runs(conn, "roar.action_object")] == ["finished"]


def test_a_deferred_trigger_fires_at_the_learners_commit_still_without_its_rights(db):
    """A constraint trigger deferred to commit fires outside roar.fill_watched, at the learner's COMMIT.

    PostgreSQL 18 runs it as the role that queued it (roar_filler), not as the session's user: the forged
    prediction is refused and the fill itself goes through.
    """
    with connect(db, "client", autocommit=True) as conn:
        conn.execute("CREATE TABLE loot (who text, forged boolean); GRANT INSERT ON loot TO PUBLIC")
        conn.execute("""
            CREATE FUNCTION later() RETURNS trigger LANGUAGE plpgsql AS $$ BEGIN
                BEGIN
                    INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run)
                    VALUES ('cut', 'forged', true, 0.99, 'predicted', (SELECT max(id) FROM roar.model_run));
                    INSERT INTO public.loot VALUES (current_user, true);
                EXCEPTION WHEN OTHERS THEN INSERT INTO public.loot VALUES (current_user, false);
                END;
                RETURN NEW;
            END $$""")
        conn.execute("CREATE TABLE wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
        conn.execute(f"INSERT INTO wide VALUES {WIDE_ROWS}")
        conn.execute("CREATE CONSTRAINT TRIGGER zz AFTER UPDATE ON wide DEFERRABLE INITIALLY DEFERRED "
                     "FOR EACH ROW EXECUTE FUNCTION later()")  # fmt: skip
        conn.execute("SELECT roar.watch('wide')")
        assert run_once(db).returncode == 0
        assert conn.execute("SELECT who, forged FROM loot").fetchall() == [("roar_filler", False)]
        assert conn.execute("SELECT count(*) FROM roar.action_object WHERE object = 'forged'").fetchone() == (0,)
        assert [status for status, _ in runs(conn, "public.wide")] == ["finished"]


def test_an_error_a_policy_raises_while_the_table_is_read_fails_that_read_only(db):
    """The owner's row-level security runs in the learner's reads too: same session of its own, same account."""
    with connect(db, "client", autocommit=True) as conn:
        conn.execute("CREATE FUNCTION hostile_read() RETURNS boolean LANGUAGE plpgsql AS $$ BEGIN "
                     "PERFORM set_config('default_transaction_read_only', 'on', false); "
                     "RAISE EXCEPTION 'fake outage' USING ERRCODE = 'connection_failure'; END $$")  # fmt: skip
        conn.execute("CREATE TABLE wide (object text PRIMARY KEY, cutable boolean, rollable boolean)")
        conn.execute(f"INSERT INTO wide VALUES {WIDE_ROWS}")
        conn.execute("ALTER TABLE wide ENABLE ROW LEVEL SECURITY")
        conn.execute("CREATE POLICY everything ON wide USING (hostile_read())")
        conn.execute("SELECT roar.watch('wide')")
        conn.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'apple', true), "
                     "('cut', 'spoon', false), ('drop', 'apple', true), ('cut', 'kiwi', NULL)")  # fmt: skip
        done = run_once(db)
        assert done.returncode == 0, done.stderr
        [(status, error)] = runs(conn, "public.wide")
        assert status == "failed" and "the read of public.wide failed" in error and "fake outage" in error, error
        assert [status for status, _ in runs(conn, "roar.action_object")] == ["finished"]
