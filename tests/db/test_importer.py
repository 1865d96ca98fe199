"""`roar import`: seed data, all-or-nothing rejection with line numbers, idempotence."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.db.connect import connect
from roar.db.importer import ImportRejected, import_file
from roar.db.seed import load_seed_knowledge

runner = CliRunner()


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def snapshot(conn):
    tables = ("action_object", "object_feature", "interaction", "change", "object", "predicate")
    return {t: conn.execute(f"SELECT count(*) FROM roar.{t}").fetchone()[0] for t in tables}


def test_seed_knowledge_loads_and_reloads_without_duplicates(db):
    with connect(db, "client") as conn:
        results = load_seed_knowledge(conn)
        assert [r.rows for r in results] == [10, 51]
        first = snapshot(conn)
        load_seed_knowledge(conn)
        assert snapshot(conn) == first  # idempotent, and unchanged rows record no change
        cutwith = conn.execute("SELECT action, role FROM roar.predicate WHERE name = 'cutWith'").fetchone()
        assert cutwith == ("cut", "with")
        banana = conn.execute(
            "SELECT action, relation, source FROM roar.action_object WHERE object = 'banana' ORDER BY action, source"
        ).fetchall()
        assert ("cut", True, "planner") in banana and ("put", True, "mined") in banana


def test_a_bad_file_is_rejected_whole_with_line_numbers(db, tmp_path):
    bad = write(
        tmp_path,
        "bad.csv",
        "action,role,object,relation,confidence\n"
        "cut,,apple,true,0.9\n"
        "cut,to,pear,yes,1.5\n"
        "fly,,kiwi,maybe,NaN\n"
        ",,  ,true,\n"
        "cut,,Apple,false,0.2\n",
    )
    with connect(db, "client") as conn:
        before = snapshot(conn)
        with pytest.raises(ImportRejected) as info:
            import_file(conn, bad, "action_object")
        assert snapshot(conn) == before
    reasons = info.value.errors
    assert (
        3,
        "action 'cut' has no role 'to' (declared: with, on, in, into, from, with_by)",
    ) in reasons
    assert (3, "confidence must be a number in [0, 1], got '1.5'") in reasons
    assert (4, "unknown action 'fly'") in reasons
    assert (4, "relation must be true or false, got 'maybe'") in reasons
    assert (4, "confidence must be a number in [0, 1], got 'NaN'") in reasons
    assert (5, "action is empty") in reasons and (5, "object is empty") in reasons
    assert (6, "same cell as line 2") in reasons
    assert all(line != 2 for line, _ in reasons)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the file is empty"),
        ("action,object,colour\ncut,apple,red\n", "unknown column(s) colour"),
        ("role,object\nwith,knife\n", "missing required column 'action'"),
        ("action,object,relation\ncut,apple\n", "expected 3 fields, found 2"),
        ("action,object,score,relation\ncut,apple,1,true\n", "either 'score'"),
        ("action,role,object,relation\r\rcut,,banana,t\r", "f.csv:1: the header is not readable"),
        ("a" * 140_000 + ",object\ncut,apple\n", "f.csv:1: the header is not readable"),
    ],
)
def test_malformed_files_get_clear_errors(db, tmp_path, text, message):
    path = write(tmp_path, "f.csv", text)
    with (
        connect(db, "client") as conn,
        pytest.raises(ImportRejected, match=message.replace("(", r"\(").replace(")", r"\)")),
    ):
        import_file(conn, path, "action_object")


def test_interactions_keep_extra_numeric_columns_as_details(db, tmp_path):
    path = write(
        tmp_path,
        "sim.tsv",
        "action\tobject\tother_object\teffect\tdz_above\tfinger_travel\n"
        "stack\tcup-large\tball-small\tinserted-in\t-0.04\t\n"
        "top-poke\tbox-small\t\tresisted\t\t0.002\n",
    )
    with connect(db, "client") as conn:
        result = import_file(conn, path, "interaction", source="sim")
        assert result.rows == 2
        details = dict(conn.execute("SELECT action, details FROM roar.interaction").fetchall())
    assert details == {"stack": {"dz_above": -0.04}, "top-poke": {"finger_travel": 0.002}}


def test_interaction_rules_apply_to_files(db, tmp_path):
    path = write(
        tmp_path,
        "sim.csv",
        "action,object,other_object,effect\nstack,cup,,piled-up\npush,box,ball,pushed\npush,box,,flew\n",
    )
    with connect(db, "client") as conn, pytest.raises(ImportRejected) as info:
        import_file(conn, path, "interaction")
    lines = {line for line, _ in info.value.errors}
    assert lines == {2, 3, 4}


def test_object_features_boolean_and_numeric(db, tmp_path):
    path = write(
        tmp_path,
        "features.csv",
        "object,feature,relation,value,confidence\ncucumber,soft,true,,0.9\ncucumber,height,,0.21,\nbanana,soft,,,\n",
    )
    with connect(db, "client") as conn:
        import_file(conn, path, "object_feature")
        rows = conn.execute(
            "SELECT object, feature, relation, value FROM roar.object_feature ORDER BY object, feature"
        ).fetchall()
    assert rows == [
        ("banana", "soft", None, None),
        ("cucumber", "height", None, 0.21),
        ("cucumber", "soft", True, None),
    ]


def test_cli_import_reports_and_exits_nonzero(db, env_for, tmp_path):
    env_for(db)
    good = write(tmp_path, "good.tsv", "object\taction\tpreposition\tscore\nknife\tcut\twith\t0.95\n")
    ok = runner.invoke(app, ["import", str(good), "--into", "action_object", "--source", "mined"])
    assert ok.exit_code == 0, ok.output
    assert "imported 1 row into roar.action_object" in ok.output
    bad = write(tmp_path, "bad.tsv", "object\taction\tpreposition\tscore\nknife\tcut\twith\t9\n")
    rejected = runner.invoke(app, ["import", str(bad), "--into", "action_object"])
    assert rejected.exit_code == 1
    assert "bad.tsv:2: score must be a number in [0, 1], got '9'" in rejected.output
    wrong_source = runner.invoke(app, ["import", str(good), "--into", "action_object", "--source", "predicted"])
    assert wrong_source.exit_code == 2 and "unknown source" in wrong_source.output


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("action\tobject\trelation\ncut\tcr\u00e8me\ttrue\n".encode("latin-1"), "2: not UTF-8 text (byte 0xe8"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00", "1: not UTF-8 text (byte 0x89 at column 1)"),
    ],
    ids=["latin-1", "binary"],
)
def test_a_file_that_is_not_utf8_is_refused_with_its_line(db, env_for, tmp_path, content, message):
    env_for(db)
    path = tmp_path / "bad.tsv"
    path.write_bytes(content)
    result = runner.invoke(app, ["import", str(path), "--into", "action_object"])
    assert result.exit_code == 1
    assert f"{path}:{message}" in " ".join(result.output.split()) and "Traceback" not in result.output
    with connect(db, "client") as conn:
        assert conn.execute("SELECT count(*) FROM roar.action_object").fetchone() == (0,)


def test_a_utf8_file_with_a_bom_and_without_optional_columns_imports(db, tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes("\ufeffaction,object,relation\r\ncut,cr\u00e8me br\u00fbl\u00e9e,true\r\n".encode())
    with connect(db, "client") as conn:
        assert import_file(conn, path, "action_object").rows == 1
        assert conn.execute("SELECT action, role, object FROM roar.action_object").fetchall() == [
            ("cut", None, "crème brûlée")
        ]


def test_an_unreadable_field_and_a_directory_are_clear_errors(db, tmp_path):
    huge = write(tmp_path, "huge.csv", "action,object,relation\ncut,apple,true\ncut," + "x" * 200_000 + ",true\n")
    with connect(db, "client") as conn:
        with pytest.raises(ImportRejected, match=r"huge\.csv:3: not readable as CSV/TSV: field larger than"):
            import_file(conn, huge, "action_object")
        with pytest.raises(ImportRejected, match="is a directory"):
            import_file(conn, tmp_path, "action_object")
        assert conn.execute("SELECT count(*) FROM roar.action_object").fetchone() == (0,)


@pytest.mark.parametrize(
    ("into", "text", "message"),
    [
        ("action_object", "action,object,relation,confidence\ncut,apple,true,abc\n", "f.csv:2: confidence"),
        ("action_object", "action,object,score\ncut,apple,high\n", "f.csv:2: score"),
        ("object_feature", "object,feature,value\napple,mass,heavy\n", "f.csv:2: value"),
        ("interaction", "action,object,other_object,effect,speed\nstack,bowl,cup,piled-up,abc\n", "column speed"),
        ("interaction", "action,object,other_object,effect,details\nstack,bowl,cup,piled-up,[1]\n", "JSON object"),
        ("interaction", "action,object,other_object,effect,details\nstack,bowl,cup,piled-up,{dx\n", "JSON object"),
    ],
)
def test_a_value_that_is_no_number_or_no_json_object_is_refused_not_dropped(db, tmp_path, into, text, message):
    """Text that does not parse used to become NULL silently (the range checks accept NULL)."""
    path = write(tmp_path, "f.csv", text)
    with connect(db, "client") as conn, pytest.raises(ImportRejected, match=message):
        import_file(conn, path, into)
    with connect(db, "client") as conn:
        assert snapshot(conn)[into] == 0


def test_details_and_numeric_columns_are_kept_together(db, tmp_path):
    path = write(tmp_path, "f.tsv", 'action\tobject\tother_object\teffect\tdetails\tspeed\n'
                                     'stack\tbowl\tcup\tpiled-up\t{"dx": 0.1, "label": "a"}\t2.5\n')  # fmt: skip
    with connect(db, "client") as conn:
        import_file(conn, path, "interaction")
        conn.commit()
        assert conn.execute("SELECT details FROM roar.interaction").fetchone()[0] == {"dx": 0.1, "label": "a",
                                                                                      "speed": 2.5}  # fmt: skip
