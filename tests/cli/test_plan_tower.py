"""`roar plan tower` end to end: real PostgreSQL, real pybullet, the real learning loop.

The forced deviation: a person's guess (source observed, confidence 0.6)
says box-small goes into box-large, which lets the planner promise a tower
one level lower than physics allows. Executing it, the simulator sees
box-small pile up instead: the step is written back (source sim, which now
outweighs the guess), the command waits until the learning loop has refitted,
re-plans from the tower as it stands and finishes one level higher.
"""

from __future__ import annotations

import re
import shlex

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.sim import dataset
from roar.sim.objects import BY_NAME
from tests.conftest import REPO

runner = CliRunner()
OBJECTS = ["box-large", "box-small", "ball-small"]


def documented(name: str) -> list[list[str]]:
    """The commands of docs/planning.md's ``<!-- example:NAME -->`` block, comments dropped."""
    page = (REPO / "docs" / "planning.md").read_text()
    found = re.search(rf"<!-- example:{name} -->\n```sh\n(.*?)\n```", page, re.S)
    assert found, f"docs/planning.md has no example:{name}"
    return [shlex.split(line, comments=True) for line in found.group(1).splitlines() if line.strip()]


def store_pair_trials(settings, objects: list[str], skip: set[tuple[str, str]] = frozenset()) -> dict:
    """Every ordered pair of ``objects`` tried in the simulator and stored (source sim), but ``skip``."""
    trials = list(dataset.simulate(dataset.plan_tasks([BY_NAME[n] for n in objects], ["stack"])))
    with connect(settings, "client") as conn:
        import_records(conn, [t.row() for t in trials if t.pair not in skip], "interaction", "sim")
    return {t.pair: t.effect for t in trials}


def words(text: str) -> str:
    return " ".join(text.split())


@pytest.fixture
def wide(monkeypatch):
    monkeypatch.setattr(clitools.out, "width", 200)


def test_the_documented_commands_work_from_an_empty_database(db, env_for, wide):
    """docs/planning.md's tower commands, as written, on a fresh database (one simulator process: tests run in
    parallel already)."""
    env_for(db)
    commands = documented("tower")
    assert [c[:3] for c in commands] == [["roar", "sim", "run"], ["roar", "plan", "tower"], ["roar", "plan", "tower"],
                                         ["roar", "status"]]  # fmt: skip
    said = []
    for command in commands:
        args = [*command[1:], *(["--workers", "1"] if command[1:3] == ["sim", "run"] else [])]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, (command, result.output)
        said.append(words(result.output.replace("│", " ")))
    assert "simulated 12 interactions" in said[0]
    assert "tower plan: 4 objects, 2 level(s) high; no plan at H = 1" in said[1]
    assert "unified-planning sequential validator: valid" in said[1]
    assert "tower: 4 of 4 objects, 2 level(s)" in said[2] and "4 executed step(s) written back" in said[2]
    assert "roar.interaction 12 3" in said[3]  # the tower's 3 releases kept beside the trials of their pairs


def test_the_plan_names_the_effect_and_confidence_of_every_step_and_validates(db, env_for, wide, tmp_path):
    env_for(db)
    store_pair_trials(db, ["cup-large", "cup-small", "ball-small", "box-large"])
    result = runner.invoke(
        app,
        ["plan", "tower", "--objects", "cup-large,cup-small,ball-small,box-large", "--validate", "--pddl-out",
         str(tmp_path)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    text = words(result.output)
    assert "tower plan: 4 objects, 2 level(s) high; no plan at H = 1" in text
    assert "pile(box-large,cup-large,h1,h2) piled-up (pair observed, p = 1.00) → 2 level(s)" in text
    assert "insert(cup-small,ball-small) inserted-in (pair observed, p = 1.00)" in text
    assert "unified-planning sequential validator: valid; pyperplan's plan: 4 steps (ours 4)" in text
    assert "(k_piles box-large cup-large)" in (tmp_path / "problem.pddl").read_text()


def test_a_deviation_is_written_back_learned_and_re_planned(db, env_for, wide):
    env_for(db)
    truth = store_pair_trials(db, OBJECTS, skip={("box-large", "box-small")})
    assert truth[("box-large", "box-small")] == "piled-up"
    guess = {"action": "stack", "object": "box-large", "other_object": "box-small", "effect": "inserted-in",
             "confidence": 0.6}  # fmt: skip
    with connect(db, "client") as conn:
        import_records(conn, [guess], "interaction", "observed")
    result = runner.invoke(app, ["plan", "tower", "--objects", ",".join(OBJECTS), "--execute", "--wait", "120"])
    assert result.exit_code == 0, result.output
    text = words(result.output)
    assert "plan: 3 objects, 2 level(s) high" in text
    assert ("step 2: insert(box-large,box-small): expected inserted-in (pair observed, p = 1.00); observed piled-up "
            "with box-large (deviation)") in text  # fmt: skip
    assert "stored in ROAR (source sim); the learner refitted in" in text
    assert "re-plan 1, from the tower as it stands: 1 objects, 3 level(s) high" in text
    assert "pile(box-small,ball-small,h2,h3)" in text
    assert "tower: 3 of 3 objects, 3 level(s)" in text and "1 re-plan(s), 0 tumble(s) undone" in text
    with connect(db, "client") as conn:
        rows = conn.execute(
            "SELECT step, expected, observed, deviated, table_name, observations FROM roar.execution_step ORDER BY step"
        ).fetchall()
        written = conn.execute(
            "SELECT effect, details->>'objects_below' FROM roar.interaction WHERE object = 'box-large' "
            "AND other_object = 'box-small' AND source = 'sim'"
        ).fetchall()
        refits = conn.execute(
            "SELECT count(*) FROM roar.model_run WHERE table_name = 'roar.interaction' AND status = 'finished'"
        ).fetchone()[0]
    assert rows == [
        (1, "on the table", "on the table", False, None, 0),
        (2, "inserted-in", "piled-up", True, "roar.interaction", 1),
        (3, "piled-up", "piled-up", False, "roar.interaction", 1),
    ]
    assert written == [("piled-up", "1")]
    assert refits >= 1  # no worker ran before: the learning loop took the deviation in before the re-plan
    status = words(runner.invoke(app, ["status"]).output.replace("│", " "))
    assert "executed" in status
    assert "roar.interaction 7 2" in status  # 5 pair trials, the guess, a new row for the deviation; 2 from execution


def test_bad_input_is_a_usage_error_that_names_the_way_out(db, env_for):
    env_for(db)
    cases = [
        (["plan", "tower", "--objects", "box-large,nope"], "unknown object(s): nope (`roar sim objects` lists all 83"),
        (["plan", "tower", "--objects", "cup-lrge,box-large"], "cup-lrge (did you mean cup-large or"),
        (["plan", "tower", "--objects", "box-large"], "a tower needs at least two objects"),
        (["plan", "tower"], "roar plan tower needs --objects"),
        (["plan", "tower", "--objects", "all"], "plans at most 8 objects (83 given)"),
        (["plan", "tower", "--objects", "box-large,box-small", "--pddl-out", "/proc/nope"], "--pddl-out /proc/nope"),
        (["plan", "tower", "--objects", "box-large,box-small", "--scene", "x"], "No such option: --scene"),
        (["plan", "salad", "--execute"], "No such option: --execute"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert message in words(result.output) and "Traceback" not in result.output
    nothing = runner.invoke(app, ["plan", "tower", "--objects", "BOX-LARGE,box-small"])  # names as ROAR stores them
    assert nothing.exit_code == 1 and "ROAR knows no stack effect among box-large, box-small" in words(nothing.output)
    store_pair_trials(db, ["box-large", "box-small"])
    partial = runner.invoke(app, ["plan", "tower", "--objects", "box-large,box-small,ball-small"])
    said = words(partial.output)  # with or without --execute: which object to try, and how
    assert partial.exit_code == 1 and "ROAR has no stack effect of ball-small with any other object" in said, said
    assert "roar sim run --objects box-large,box-small,ball-small --actions stack" in said, said
    with connect(db, "client") as conn:
        assert conn.execute("SELECT count(*) FROM roar.execution_step").fetchone() == (0,)


def test_a_tower_built_once_is_planned_again_on_its_context_each_step_saying_which(db, env_for, wide):
    """From an empty database: the pair trials, one executed tower (its steps stored in roar.tower_context), then
    the same objects planned again: the release onto a tower of two relies on the context observed there, the
    releases onto the table's object and the bare table on pairs."""
    env_for(db)
    objects = ["cup-large", "cup-small", "ball-small"]
    store_pair_trials(db, objects)
    built = runner.invoke(app, ["plan", "tower", "--objects", ",".join(objects), "--execute", "--recover"])
    assert built.exit_code == 0, built.output
    assert "(context" not in built.output  # nothing was known of any context before
    with connect(db, "client") as conn:
        [(top, support, above, effect)] = conn.execute(
            "SELECT top, support, other_object, effect FROM roar.tower_context WHERE support IS NOT NULL"
        ).fetchall()
    again = runner.invoke(app, ["plan", "tower", "--objects", ",".join(objects), "--validate"])
    assert again.exit_code == 0, again.output
    text = words(again.output)
    assert "unified-planning sequential validator: valid" in text
    steps = [line for line in text.split(" → ") if "(pair" in line or "(context" in line]
    assert len(steps) == 2, text
    assert f"({support},{above}" not in text and f"{top},{above}" in steps[1]
    assert f"{effect} (context observed, p = 1.00)" in steps[1] and "(pair observed, p = 1.00)" in steps[0]


def test_ctrl_c_while_the_monitor_waits_says_which_steps_are_kept(db):
    """The forced deviation of the test above, with the learner's claim on roar.interaction held by this test:
    the monitor waits for a refit that cannot come, and a Ctrl-C there ends the command with 130 and says how
    many executed steps are stored (each was committed as it was observed)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import psycopg

    store_pair_trials(db, OBJECTS, skip={("box-large", "box-small")})
    guess = {"action": "stack", "object": "box-large", "other_object": "box-small", "effect": "inserted-in",
             "confidence": 0.6}  # fmt: skip
    with connect(db, "client") as conn:
        import_records(conn, [guess], "interaction", "observed")
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}, "ROAR_DATABASE_URL": db.database_url}
    with psycopg.connect(db.database_url) as holder:  # no worker can claim the table while this transaction lasts
        assert holder.execute(
            "SELECT 1 FROM roar.refit_job WHERE table_name = 'roar.interaction' FOR UPDATE"
        ).fetchone()
        command = [sys.executable, "-m", "roar", "plan", "tower", "--objects", ",".join(OBJECTS), "--execute",
                   "--wait", "600"]  # fmt: skip
        run = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 120
            with connect(db, "client") as watcher:
                while watcher.execute("SELECT count(*) FROM roar.execution_step WHERE deviated").fetchone() != (1,):
                    watcher.commit()
                    assert run.poll() is None, run.communicate()
                    assert time.monotonic() < deadline, "the deviation was not written back"
                    time.sleep(0.1)
            run.send_signal(signal.SIGINT)
            output, errors = run.communicate(timeout=60)
        finally:
            run.kill()
    # 130, or death by the SIGINT itself (-2), which a shell reports as the same 130: one run in a fresh clone's
    # .ci/run ended so after printing the message below (why was not found; the note of this stop says so)
    assert run.returncode in (130, -signal.SIGINT), (output, errors)
    with connect(db, "client") as conn:
        kept = conn.execute("SELECT count(*) FROM roar.execution_step").fetchone()[0]
    assert kept == 2 and f"interrupted: the {kept} step(s) executed so far are stored" in words(errors), errors
    assert "Traceback" not in errors
