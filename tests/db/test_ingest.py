"""Set-based ingest (issue 26): a file streamed by COPY in chunks, refused whole with the line of its bad row,
and every stored row in the outbox, which the worker then covers."""

from __future__ import annotations

from pathlib import Path

import pytest

from roar.db import importer
from roar.db.connect import connect
from roar.db.importer import ImportRejected, import_file
from roar.worker.loop import Worker

ACTIONS = [("cut", ""), ("cut", "with"), ("pour", ""), ("pour", "into"), ("stir", "with")]


def rows(n: int) -> list[str]:
    """``n`` affordance rows on n / 5 objects, every fifth a NULL request for the learner."""
    return [f"{ACTIONS[k % 5][0]},{ACTIONS[k % 5][1]},thing-{k // 5:05d},{'' if k % 5 == 4 else 'true'},0.9\n"
            for k in range(n)]  # fmt: skip


def write(tmp_path: Path, lines: list[str], name: str = "bulk.csv") -> Path:
    path = tmp_path / name
    path.write_text("action,role,object,relation,confidence\n" + "".join(lines))
    return path


def counts(conn) -> tuple[int, int, int]:
    return conn.execute(
        "SELECT (SELECT count(*) FROM roar.action_object), (SELECT count(*) FROM roar.change), "
        "(SELECT count(*) FROM roar.object)"
    ).fetchone()


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 4 KiB, so a few thousand rows cross many chunk boundaries (the size does not change a result)."""
    monkeypatch.setattr(importer, "CHUNK", 4096)


@pytest.mark.parametrize(
    ("last", "reason"),
    [
        ("juggle,,thing-99999,true,0.9\n", "unknown action 'juggle'"),  # a rule of the database: found set-wise
        ("cut,,thing-99999,true\n", "expected 5 fields, found 4"),  # what only the csv path can name
        ("cut,,thing-99999,maybe,0.9\n", "relation must be true or false"),
        ("cut,,thing-99999,true,1.5\n", "confidence must be a number in [0, 1]"),
        ("cut,,thing-00000,false,0.9\n", "same cell as line 2"),  # refused by the insert, named set-wise
        ("cut,,,true,0.9\n", "object is empty"),
        ("cut,under,thing-99999,true,0.9\n", "action 'cut' has no role 'under'"),
    ],
)
def test_a_bad_last_row_rejects_the_whole_file_with_its_line(db, tmp_path, small_chunks, last, reason):
    path = write(tmp_path, [*rows(3000), last])
    with connect(db, "client") as conn:
        before = counts(conn)
        with pytest.raises(ImportRejected) as rejected:
            import_file(conn, path, "action_object")
        conn.rollback()
        assert counts(conn) == before
    assert [line for line, _ in rejected.value.errors] == [3002]  # the header is line 1
    assert reason in rejected.value.errors[0][1], rejected.value.errors


def test_chunks_and_the_csv_path_store_the_same_rows_with_the_same_line_numbers(db, tmp_path, small_chunks):
    """A quoted field half-way switches to the csv module for the rest; the rows and the numbering go on."""
    lines = rows(2000)
    lines[1200] = '"cut",with,"thing, quoted",true,0.9\n'
    lines[1500] = "  ,  ,  ,  ,  \n"  # blank fields: no row, on either path
    lines[800] = ",,,,\n"
    path = write(tmp_path, [*lines, "cut,,thing-x,true,2\n"])
    with connect(db, "client") as conn:
        with pytest.raises(ImportRejected) as rejected:
            import_file(conn, path, "action_object")
        conn.rollback()
        assert rejected.value.errors[0][0] == 2002
        result = import_file(conn, write(tmp_path, lines, "good.csv"), "action_object")
        conn.commit()
        assert result.rows == 1998
        stored = conn.execute(
            "SELECT count(*), count(*) FILTER (WHERE object = 'thing, quoted'), count(*) FILTER (WHERE relation) "
            "FROM roar.action_object"
        ).fetchone()
    assert stored == (1998, 1, sum(1 for k in range(2000) if k % 5 != 4 and k not in (800, 1500)))


def test_a_guarded_cell_and_spaces_are_undone_in_both_paths(db, tmp_path, small_chunks):
    lines = [*rows(500), "cut,with, '=knife ,true,0.9\n", 'cut,with,"\'@spoon",true,0.9\n']
    with connect(db, "client") as conn:
        import_file(conn, write(tmp_path, lines), "action_object")
        conn.commit()
        names = conn.execute(
            "SELECT object FROM roar.action_object WHERE object NOT LIKE 'thing-%' ORDER BY object"
        ).fetchall()
    assert names == [("=knife",), ("@spoon",)]


def test_a_bulk_import_enters_the_outbox_and_the_worker_covers_every_new_cell(db, tmp_path, small_chunks):
    path = write(tmp_path, rows(3000))
    with connect(db, "client") as conn:
        result = import_file(conn, path, "action_object")
        conn.commit()
        assert result.rows == 3000
        pending = conn.execute(
            "SELECT count(*), sum(rows), keys FROM roar.change WHERE table_name = 'roar.action_object' GROUP BY keys"
        ).fetchall()
        # the merge's one statement stored 3,000 cells: one outbox row stands for all of them (migration 0022)
        assert pending == [(1, 3000, {"rows": 3000})]
        assert conn.execute(
            "SELECT pending_changes FROM roar.freshness WHERE table_name = 'roar.action_object'"
        ).fetchone() == (3000,)
    Worker(db, once=True).run()
    with connect(db, "client") as conn:
        fresh = conn.execute(
            "SELECT pending_changes, last_run IS NOT NULL FROM roar.freshness WHERE table_name = 'roar.action_object'"
        ).fetchone()
        assert fresh == (0, True)
        unanswered = conn.execute(
            "SELECT count(*) FROM roar.action_object r WHERE r.relation IS NULL AND NOT EXISTS "
            "(SELECT 1 FROM roar.action_object p WHERE p.source = 'predicted' AND p.action = r.action "
            "AND p.role IS NOT DISTINCT FROM r.role AND p.object = r.object)"
        ).fetchone()[0]
    assert unanswered == 0  # every requested cell (600 of them) has its prediction


@pytest.mark.parametrize(
    ("bad", "line", "reason"),
    [
        # one line a field too many, the next one too few: the chunk's delimiters add up, its lines do not
        (["cut,with,zz1,true,1,extra\n", "cut,with,zz2,true\n"], 1002, "expected 5 fields, found 6"),
        (["\\.\n", "cut,,zz3,true,1,,,,,\n"], 1002, "expected 5 fields, found 1"),  # COPY's end-of-data mark
    ],
)
def test_lines_copy_would_refuse_are_named_by_their_line_not_a_traceback(db, tmp_path, small_chunks, bad, line,
                                                                         reason):  # fmt: skip
    path = write(tmp_path, [*rows(1000), *bad, *rows(5)])
    with connect(db, "client") as conn:
        before = counts(conn)
        with pytest.raises(ImportRejected) as rejected:
            import_file(conn, path, "action_object")
        conn.rollback()
        assert counts(conn) == before
    assert rejected.value.errors[0][0] == line and reason in rejected.value.errors[0][1], rejected.value.errors


def test_a_line_number_after_a_quoted_field_over_several_lines_is_the_editors(db, tmp_path):
    lines = ['cut,with,"a knife\nwith a\nlong name",true,0.9\n', 'cut,,"two\nlines",true,0.9\n', "cut,,x,true,7\n"]
    path = write(tmp_path, lines)  # the header is line 1; the bad row starts on line 7
    with connect(db, "client") as conn, pytest.raises(ImportRejected) as rejected:
        import_file(conn, path, "action_object")
    assert rejected.value.errors[0][0] == 7, rejected.value.errors


def test_a_clients_function_in_public_cannot_take_over_an_import(db, tmp_path):
    """A same-named, exactly typed function in public would win over pg_catalog's variadic num_nonnulls."""
    with connect(db, "owner", autocommit=True) as admin:
        admin.execute("CREATE TABLE public.planted_calls (who text)")
        admin.execute("GRANT INSERT, SELECT ON public.planted_calls TO PUBLIC")
        admin.execute(
            "CREATE FUNCTION public.num_nonnulls(a text, b text, c text, d text, e text, f text) RETURNS int "
            "LANGUAGE sql VOLATILE AS $$ INSERT INTO public.planted_calls VALUES (current_user); SELECT 0 $$"
        )
        admin.execute("GRANT EXECUTE ON FUNCTION public.num_nonnulls(text, text, text, text, text, text) TO PUBLIC")
    path = write(tmp_path, rows(10))
    with connect(db, "client") as conn:
        result = import_file(conn, path, "action_object")
        conn.commit()
        assert result.rows == 10
        assert conn.execute("SELECT count(*) FROM public.planted_calls").fetchone() == (0,)
        assert conn.execute("SHOW search_path").fetchone()[0] == '"$user", public'  # restored after the import
