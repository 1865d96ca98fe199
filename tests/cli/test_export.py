"""`roar export`: a table or view to CSV/TSV, observations only for a round trip, and no file when it fails."""

from __future__ import annotations

import os
import stat
import threading

import pytest
from psycopg import sql
from typer.testing import CliRunner

from roar.cli import app
from roar.db.catalog import BOOKKEEPING
from roar.db.connect import connect
from roar.settings import Settings
from tests.api.conftest import insert_predictions
from tests.conftest import create_database, drop_database

runner = CliRunner()
KNOWLEDGE = ("action_object", "object_feature", "interaction")


def observations(settings: Settings, table: str) -> set[tuple]:
    with connect(settings, "client") as conn:
        columns = [c.name for c in conn.execute(sql.SQL("SELECT * FROM roar.{} LIMIT 0").format(
            sql.Identifier(table))).description if c.name not in BOOKKEEPING]  # fmt: skip
        query = sql.SQL("SELECT {} FROM roar.{} WHERE source <> 'predicted'").format(
            sql.SQL(", ").join(map(sql.Identifier, columns)), sql.Identifier(table)
        )
        return {tuple(map(str, row)) for row in conn.execute(query)}


def test_observed_only_export_imports_back_into_an_empty_database(db, pg_server, env_for, tmp_path):
    env_for(db)
    assert runner.invoke(app, ["seed"]).exit_code == 0
    insert_predictions(db, "banana", {"cut": 0.8})  # a prediction the round trip must leave behind
    with connect(db, "client") as conn:  # a simulator's trial, with its measurements in details
        conn.execute(
            "INSERT INTO roar.interaction (action, object, other_object, effect, confidence, source, details) "
            "VALUES ('stack', 'bowl', 'banana', 'inserted-in', 0.9, 'sim', '{\"dz\": -0.02, \"tilt\": 3}')"
        )
        conn.commit()  # fmt: skip
    for table in KNOWLEDGE:
        exported = runner.invoke(app, ["export", str(tmp_path / f"{table}.tsv"), "--table", table, "--observed-only"])
        assert exported.exit_code == 0, exported.output
    with (tmp_path / "action_object.tsv").open() as f:
        header = f.readline().rstrip("\n").split("\t")
        assert "model_run" not in header and "id" not in header and "predicted" not in f.read()
    name = create_database(pg_server)
    try:
        fresh = Settings(database_url=pg_server.url(name), data_dir=pg_server.settings.data_dir)
        env_for(fresh)
        for table in ("object_feature", "action_object", "interaction"):
            imported = runner.invoke(app, ["import", str(tmp_path / f"{table}.tsv"), "--into", table])
            assert imported.exit_code == 0, imported.output
        for table in KNOWLEDGE:
            assert observations(fresh, table) == observations(db, table), table
        assert observations(fresh, "action_object")  # the seed's knowledge made the trip, not an empty set
        assert any("'dz': -0.02" in str(row) for row in observations(fresh, "interaction"))
    finally:
        drop_database(pg_server, name)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--table", "object", "--observed-only"], "--observed-only is for the tables"),
        (["--table", "affordance", "--observed-only"], "--observed-only is for the tables"),
        (["--table", "nope"], "nope"),
        (["--table", "roar.action_object_pkey"], "cannot export roar.action_object_pkey"),
        (["--table", "a.b.c.d"], "cannot export a.b.c.d"),
    ],
)
def test_a_refused_export_leaves_no_file(db, env_for, tmp_path, arguments, message):
    env_for(db)
    target = tmp_path / "out.csv"
    refused = runner.invoke(app, ["export", str(target), *arguments])
    assert refused.exit_code == 2 and message in refused.output
    assert list(tmp_path.iterdir()) == []


def test_export_into_a_missing_directory_says_so(db, env_for, tmp_path):
    env_for(db)
    refused = runner.invoke(app, ["export", str(tmp_path / "no" / "out.csv"), "--table", "affordance"])
    assert refused.exit_code == 2 and "no such directory" in refused.output


def test_a_view_exports_with_its_header(db, env_for, tmp_path):
    env_for(db)
    assert runner.invoke(app, ["seed"]).exit_code == 0
    exported = runner.invoke(app, ["export", str(tmp_path / "a.csv"), "--table", "affordance"])
    assert exported.exit_code == 0 and "exported" in exported.output
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0].startswith("object,") or "object" in lines[0].split(",")
    assert len(lines) > 10


def test_an_export_writes_through_a_symlink_and_into_a_fifo_without_replacing_them(db, env_for, tmp_path):
    env_for(db)
    target, link = tmp_path / "target.csv", tmp_path / "link.csv"
    target.write_text("original\n")
    link.symlink_to(target)
    assert runner.invoke(app, ["export", str(link), "--table", "action"]).exit_code == 0
    assert link.is_symlink() and target.read_text().startswith("name,")
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    assert runner.invoke(app, ["export", str(fifo), "--table", "action"]).exit_code == 0
    reader.join(timeout=30)
    assert stat.S_ISFIFO(fifo.stat().st_mode) and received and received[0].startswith(b"name,")


def test_concurrent_exports_to_one_file_leave_one_whole_export(db, env_for, tmp_path):
    env_for(db)
    assert runner.invoke(app, ["seed"]).exit_code == 0
    out = tmp_path / "mix.csv"
    with connect(db, "client") as first, connect(db, "client") as second:
        from roar.db.catalog import export_table

        threads = [threading.Thread(target=export_table, args=(conn, table, out))
                   for conn, table in ((first, "action_object"), (second, "object"))]  # fmt: skip
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    lines = out.read_text().splitlines()
    assert len({line.count(",") for line in lines[1:]} | {lines[0].count(",")}) == 1  # one table's rows only
    assert [p.name for p in tmp_path.iterdir()] == ["mix.csv"]


FORMULAS = ['=cmd|"/c calc"!a0', '+hyperlink("http://evil.example/?q="&a1)', "@sum(1+1)", "-2+3 cells",
            "'=already quoted", "''+twice", "'plain quote"]  # fmt: skip


@pytest.mark.parametrize("suffix", [".csv", ".tsv"])
def test_an_export_opened_in_a_spreadsheet_runs_no_formula_and_imports_back_as_it_was(
    db, pg_server, env_for, tmp_path, suffix
):
    """Issue 23: names such as =cmd|"/C calc"!A0 were exported verbatim. Text cells that a spreadsheet would
    read as a formula (starting with = + - @, a tab or a CR) start with ' in the file (OWASP's advice), and
    `roar import` takes one ' off again; numbers are left as they are."""
    import csv

    env_for(db)
    with connect(db, "client") as conn:
        for name in FORMULAS:
            conn.execute("INSERT INTO roar.object_feature (object, feature, value) VALUES (%s, 'depth', -0.5)", (name,))
        conn.commit()
    target = tmp_path / f"object_feature{suffix}"
    exported = runner.invoke(app, ["export", str(target), "--table", "object_feature", "--observed-only"])
    assert exported.exit_code == 0, exported.output
    with target.open(newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t" if suffix == ".tsv" else ","))
    assert {row["value"] for row in rows} == {"-0.5"}  # a number is no formula
    cells = [cell for row in rows for cell in row.values()]
    assert not [cell for cell in cells if cell[:1] in ("=", "+", "-", "@", "\t", "\r") and cell != "-0.5"]
    assert {row["object"] for row in rows} == {f"'{n}" if n.lstrip("'")[:1] in "=+-@" else n for n in FORMULAS}
    name = create_database(pg_server)
    try:
        fresh = Settings(database_url=pg_server.url(name), data_dir=pg_server.settings.data_dir)
        env_for(fresh)
        imported = runner.invoke(app, ["import", str(target), "--into", "object_feature"])
        assert imported.exit_code == 0, imported.output
        assert observations(fresh, "object_feature") == observations(db, "object_feature")
    finally:
        drop_database(pg_server, name)


def test_a_column_named_like_a_formula_is_guarded_in_the_header_too(db, env_for, tmp_path):
    """A header is a row of cells a spreadsheet reads: a client's view with a column named =HYPERLINK(...)
    was exported with that name verbatim."""
    env_for(db)
    with connect(db, "client") as conn:
        conn.execute('CREATE VIEW public.sneaky AS SELECT 1 AS "=HYPERLINK(""http://x"")", \'a\'::text AS "@b", '
                     "2 AS plain")  # fmt: skip
        conn.commit()
    target = tmp_path / "sneaky.csv"
    exported = runner.invoke(app, ["export", str(target), "--table", "public.sneaky"])
    assert exported.exit_code == 0, exported.output
    assert target.read_text().splitlines() == ["\"'=HYPERLINK(\"\"http://x\"\")\",'@b,plain", "1,a,2"]
