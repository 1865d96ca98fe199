"""`roar status` fits the terminal: whole table names and times on one line each, or one block per table."""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools

runner = CliRunner()


@pytest.fixture
def learned(db, env_for):
    env_for(db)
    assert runner.invoke(app, ["seed"]).exit_code == 0
    assert runner.invoke(app, ["worker", "--once"]).exit_code == 0
    return db


def test_at_80_columns_every_name_and_time_is_whole_on_its_line(learned, monkeypatch):
    monkeypatch.setattr(clitools.out, "width", 80)
    done = runner.invoke(app, ["status"])
    assert done.exit_code == 0, done.output
    lines = done.output.splitlines()
    assert all(len(line) <= 80 for line in lines), lines
    for table in ("roar.action_object", "roar.object_feature", "roar.interaction"):
        (line,) = [line for line in lines if line.strip().startswith(table)]
        assert "…" not in line
    (affordances,) = [line for line in lines if line.strip().startswith("roar.action_object")]
    assert re.search(r"\d\d:\d\d:\d\d$", affordances.rstrip()), affordances  # the last run's time, not cut


def test_a_narrow_terminal_gets_one_block_per_table(learned, monkeypatch):
    monkeypatch.setattr(clitools.out, "width", 40)
    done = runner.invoke(app, ["status"])
    assert done.exit_code == 0, done.output
    lines = done.output.splitlines()
    assert "roar.action_object" in lines and "roar.object_feature" in lines
    assert any(re.fullmatch(r"  last run  \d\d:\d\d:\d\d", line) for line in lines)


def test_a_refit_under_way_is_shown(learned, monkeypatch):
    """A selection over a large table ran 17 minutes while `roar status` showed only the pending changes."""
    from roar.db.connect import connect

    monkeypatch.setattr(clitools.out, "width", 200)
    assert "a refit is running" not in runner.invoke(app, ["status"]).output
    with connect(learned, "learner") as conn:  # what a worker's claim writes as its run starts
        conn.execute("INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.interaction', 'to be chosen')")
        conn.commit()
    done = runner.invoke(app, ["status"])
    assert done.exit_code == 0, done.output
    assert re.search(r"roar\.interaction: a refit is running since \d\d:\d\d:\d\d", done.output), done.output
