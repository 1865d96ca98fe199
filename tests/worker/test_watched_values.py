"""Values of a watched table the learner cannot use are skipped and reported, never a failed refit (issue 23, 9).

A column's type is checked when the table is watched (tests/db/test_least_privilege.py); its values arrive
at any time after: NaN and infinities in a double column, numbers beyond double precision in a numeric one.
"""

from __future__ import annotations

from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools
from roar.db.connect import connect
from tests.worker.test_worker import run_once

ROWS = [(f"thing-{i}", i % 2 == 0, float(i), i * 10) for i in range(12)]


def test_cells_the_learner_cannot_use_are_left_alone_and_reported(db, env_for, monkeypatch):
    with connect(db, "client", autocommit=True) as conn:
        conn.execute("CREATE TABLE wide (object text PRIMARY KEY, round boolean, height double precision, "
                     "weight numeric)")  # fmt: skip
        with conn.cursor() as cur:
            cur.executemany("INSERT INTO wide VALUES (%s, %s, %s, %s)", ROWS)
        conn.execute("UPDATE wide SET height = 'NaN' WHERE object = 'thing-1'")
        conn.execute("UPDATE wide SET height = 'Infinity' WHERE object = 'thing-2'")
        conn.execute("UPDATE wide SET height = '-Infinity' WHERE object = 'thing-3'")
        conn.execute("UPDATE wide SET weight = 1e400 WHERE object = 'thing-4'")
        conn.execute("UPDATE wide SET weight = 'NaN' WHERE object = 'thing-5'")
        conn.execute("INSERT INTO wide VALUES ('pear', NULL, NULL, NULL)")
        conn.execute("SELECT roar.watch('wide')")
        done = run_once(db)
        assert done.returncode == 0, done.stderr
        [(status, skipped, error)] = conn.execute(
            "SELECT status, metrics->'skipped_cells', metrics->>'error' FROM roar.model_run"
        ).fetchall()
        assert (status, error) == ("finished", None)
        assert skipped == {"height": 3, "weight": 2}
        assert conn.execute("SELECT height::text, weight::text FROM wide WHERE object IN ('thing-1', 'thing-5') "
                            "ORDER BY object").fetchall() == [("NaN", "10"), ("5", "NaN")]  # fmt: skip
        pear = conn.execute("SELECT round IS NOT NULL, height IS NOT NULL, weight IS NOT NULL FROM wide "
                            "WHERE object = 'pear'").fetchone()  # fmt: skip
        assert pear == (True, True, True)
        assert conn.execute("SELECT count(*) FROM roar.cell_prediction WHERE row_key->>'object' LIKE 'thing-%' "
                            "AND column_name IN ('height', 'weight')").fetchone() == (0,)  # fmt: skip
    env_for(db)
    monkeypatch.setattr(clitools.out, "width", 200)
    shown = CliRunner().invoke(app, ["models", "--table", "public.wide"])
    assert shown.exit_code == 0, shown.output
    assert "skipped 5 cell(s) the learner cannot use (NaN, infinite, beyond double precision): height 3, " \
           "weight 2" in shown.output  # fmt: skip
