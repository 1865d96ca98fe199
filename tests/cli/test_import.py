"""`roar import` of what is not a plain CSV file: a clear error, never a traceback (issue 23, defect 11)."""

from __future__ import annotations

import os
import threading

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools
from roar.db.connect import connect

runner = CliRunner()


def imported(*arguments: str):
    result = runner.invoke(app, ["import", *arguments])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception  # no traceback
    return result


@pytest.fixture
def wide(monkeypatch):
    monkeypatch.setattr(clitools.err, "width", 400)
    monkeypatch.setattr(clitools.out, "width", 400)


def test_the_processes_own_memory_is_refused_clearly(db, env_for, wide):
    env_for(db)
    result = imported("/proc/self/mem", "--into", "action_object")
    assert result.exit_code == 1
    assert "/proc/self/mem: cannot be read (Input/output error)" in result.output, result.output


@pytest.mark.parametrize(("make", "says"), [
    (lambda p: p.mkdir(), "is a directory, not a file"),
    (lambda p: None, "no such file"),
])  # fmt: skip
def test_a_directory_is_not_reported_missing(db, env_for, wide, tmp_path, make, says):
    env_for(db)
    target = tmp_path / "data.csv"
    make(target)
    result = imported(str(target), "--into", "action_object")
    assert result.exit_code == 2 and says in result.output, result.output


def test_a_character_device_is_refused_and_a_fifo_is_read(db, env_for, wide, tmp_path):
    """A pipe is a file to read once (`roar import <(zcat x.csv.gz)`); /dev/zero would never end."""
    env_for(db)
    result = imported("/dev/zero", "--into", "action_object")
    assert result.exit_code == 2 and "/dev/zero is a character device, not a file" in result.output, result.output
    fifo = tmp_path / "rows.csv"
    os.mkfifo(fifo)

    def feed() -> None:
        with fifo.open("w") as f:
            f.write("action,object,relation\ncut,knife,false\n")

    writer = threading.Thread(target=feed)
    writer.start()
    result = imported(str(fifo), "--into", "action_object")
    writer.join(timeout=30)
    assert result.exit_code == 0, result.output
    with connect(db, "client") as conn:
        assert conn.execute("SELECT object, relation FROM roar.action_object").fetchall() == [("knife", False)]


def test_an_endless_line_is_refused_not_read_into_memory(db, env_for, wide, tmp_path):
    env_for(db)
    target = tmp_path / "long.csv"
    target.write_bytes(b"action,object,relation\ncut," + b"k" * (2 * 2**20) + b",true\n")
    result = imported(str(target), "--into", "action_object")
    assert result.exit_code == 1 and "long.csv:2: the line is longer than 1 MiB" in result.output, result.output


def test_file_contents_in_an_error_are_shown_as_they_are(db, env_for, wide, tmp_path):
    """Issue 23: `root:x:0` was shown as `root❌0` (an emoji code) and a `[/]` in a file broke the message."""
    env_for(db)
    target = tmp_path / "passwd.csv"
    target.write_text("action,object,relation\nroot:x:0,[bold red]x[/],maybe\n")
    result = imported(str(target), "--into", "action_object")
    assert result.exit_code == 1, result.output
    assert "unknown action 'root:x:0'" in result.output and "❌" not in result.output
    assert "relation must be true or false, got 'maybe'" in result.output
    weird = tmp_path / "[/]:x:.csv"
    result = imported(str(weird), "--into", "action_object")
    assert result.exit_code == 2 and "no such file: " + str(weird) in result.output, result.output


def test_wordnet_categories_reach_an_empty_database_and_unknown_names_are_named(db, env_for, wordnet_cache):
    """docs/taxonomy.md's first command, on a database that holds nothing yet."""
    env_for(db)
    result = imported("wordnet", "--objects", "courgette, blorf, Courgette,ｃｏｕｒｇｅｔｔｅ")  # one object, thrice
    assert result.exit_code == 0, result.output
    assert "courgette: zucchini.n.02" in result.output and "not in WordNet as nouns: blorf" in result.output
    assert result.output.count("courgette: zucchini.n.02") == 1 and "1 object(s) categorised" in result.output
    with connect(db, "client") as conn:
        above = {c for (c,) in conn.execute(
            "SELECT category FROM roar.object_category_closure WHERE object = 'courgette'")}  # fmt: skip
    assert {"zucchini.n.02", "vegetable.n.01", "produce.n.01", "food.n.02"} <= above
    empty = imported("wordnet", "--objects", " , ")
    assert empty.exit_code == 2 and "--objects names no object" in empty.output, empty.output


def test_importing_a_file_again_says_nothing_changed(db, env_for, wide, tmp_path):
    """A new user re-imported a file and read "imported 5 rows" twice, as if it had stored them again."""
    env_for(db)
    target = tmp_path / "facts.csv"
    target.write_text("action,role,object,relation,confidence\ncut,,pear,true,0.9\ncut,with,knife,true,0.8\n")
    first = imported(str(target), "--into", "action_object")
    assert first.exit_code == 0 and "imported 2 rows into roar.action_object\n" in first.output, first.output
    again = imported(str(target), "--into", "action_object")
    assert again.exit_code == 0, again.output
    assert "imported 2 rows into roar.action_object; nothing changed: the table held them as they are" in again.output
    target.write_text("action,role,object,relation,confidence\ncut,,pear,false,0.9\ncut,with,knife,true,0.8\n")
    one = imported(str(target), "--into", "action_object")
    assert "imported 2 rows into roar.action_object; 1 changed, the others were held as they are" in one.output


def test_a_misspelt_object_for_wordnet_gets_a_did_you_mean(db, env_for, wordnet_cache):
    env_for(db)
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.object (name) VALUES ('banana'), ('bandana')")
        conn.commit()
    result = imported("wordnet", "--objects", "bananna")
    assert result.exit_code == 0, result.output
    assert "not in WordNet as nouns: bananna (did you mean banana or bandana?)" in " ".join(result.output.split())
